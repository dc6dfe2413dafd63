"""The demo page's router on its own (no model): page, assets, samples, and what it refuses to serve."""

from __future__ import annotations

import io
import re

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from PIL import Image

from service import web

MAX_SAMPLE_BYTES = 150 * 1024


@pytest.fixture(scope="module")
def client() -> TestClient:
    app = FastAPI()
    app.include_router(web.router)
    return TestClient(app)


def test_page_is_served_at_the_root_with_its_assets(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    assets = re.findall(r'(?:src|href)="(/static/[^"]+)"', page.text)
    assert "/static/app.js" in assets and "/static/style.css" in assets
    for asset in assets:
        response = client.get(asset)
        assert response.status_code == 200, asset
        assert response.content, asset
    assert "javascript" in client.get("/static/app.js").headers["content-type"]
    assert client.get("/static/style.css").headers["content-type"].startswith("text/css")


@pytest.mark.parametrize("name", ["index.html", "app.js", "style.css"])
def test_page_loads_nothing_from_other_hosts(name: str) -> None:
    text = (web.STATIC_DIR / name).read_text()
    external = re.findall(r"""(?:https?:)?//[a-z0-9.-]+\.[a-z]{2,}""", text, re.IGNORECASE)
    assert not external, f"{name} refers to other hosts (the page must work offline): {external}"


@pytest.mark.parametrize(
    "path",
    [
        "/static/%2e%2e/web.py",
        "/static/..%2fweb.py",
        "/static/%2e%2e/%2e%2e/pyproject.toml",
        "/static/nope.js",
        "/static/",
    ],
)
def test_static_serves_nothing_outside_its_folder_or_missing(client: TestClient, path: str) -> None:
    response = client.get(path)
    assert response.status_code == 404
    assert "def " not in response.text


def test_samples_lists_small_bundled_fisheye_frames(client: TestClient) -> None:
    response = client.get("/samples")
    assert response.status_code == 200
    samples = response.json()
    assert len(samples) >= 3, "the page promises a few bundled samples (run scripts/make_samples)"
    for sample in samples:
        image_response = client.get(sample["url"])
        assert image_response.status_code == 200, sample
        assert len(image_response.content) == sample["bytes"] <= MAX_SAMPLE_BYTES, sample
        with Image.open(io.BytesIO(image_response.content)) as image:
            assert image.size == (sample["width"], sample["height"])
            assert min(image.size) >= 256 and max(image.size) <= 640, sample


def test_samples_skip_files_that_are_not_images(tmp_path) -> None:
    Image.new("RGB", (32, 24)).save(tmp_path / "frame.png")
    (tmp_path / "broken.png").write_bytes(b"not an image")
    (tmp_path / "notes.txt").write_text("hello")
    listed = web.bundled_samples(tmp_path)
    assert [(s.name, s.width, s.height) for s in listed] == [("frame.png", 32, 24)]
