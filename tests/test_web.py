"""The demo page's router on its own (no model): page, assets, samples, and what it refuses to serve."""

from __future__ import annotations

import importlib.util
import io
import re

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from PIL import Image

from service.http import web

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


def test_each_sample_has_its_ground_truth(client: TestClient) -> None:
    for sample in client.get("/samples").json():
        image = client.get(sample["truth_image_url"])
        label = client.get(sample["truth_label_url"])
        assert image.status_code == label.status_code == 200, sample
        with Image.open(io.BytesIO(image.content)) as truth, Image.open(io.BytesIO(label.content)) as labels:
            assert truth.size == labels.size == (sample["width"], sample["height"])
            assert labels.mode == "L"


def test_bundled_samples_are_what_make_samples_generates(tmp_path) -> None:
    import numpy as np

    spec = importlib.util.spec_from_file_location(
        "make_samples", web.STATIC_DIR.parents[1] / "scripts" / "make_samples.py"
    )
    make_samples = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_samples)
    seed = make_samples.SAMPLE_SEEDS[0]
    make_samples.write_samples(tmp_path, seeds=(seed,))
    name = make_samples.sample_name(seed)
    for relative in (f"{name}.jpg", f"truth/{name}.image.jpg", f"truth/{name}.label.png"):
        fresh = np.asarray(Image.open(tmp_path / relative), dtype=np.int16)
        bundled = np.asarray(Image.open(web.SAMPLES_DIR / relative), dtype=np.int16)
        assert fresh.shape == bundled.shape, relative
        # JPEG decoders may differ by a level or two across libjpeg builds; labels must match exactly.
        tolerance = 0 if relative.endswith(".png") else 2.0
        assert np.abs(fresh - bundled).mean() <= tolerance, f"{relative} is stale: run scripts/make_samples"


@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_api_docs_load_their_assets_from_the_service_not_a_cdn(path: str) -> None:
    from service.core.serving import ServingCore
    from service.core.settings import ServiceSettings
    from service.http.app import create_app

    app_client = TestClient(create_app(ServingCore(ServiceSettings())))  # the model is never started
    page = app_client.get(path)
    assert page.status_code == 200
    assert not re.findall(r"https?://[^\s\"'<>]+", page.text), f"{path} loads from other hosts"
    assets = re.findall(r'(?:src|href)="(/static/[^"]+)"', page.text)
    assert any(asset.endswith(".js") for asset in assets), assets
    for asset in assets:
        assert app_client.get(asset).status_code == 200, asset
