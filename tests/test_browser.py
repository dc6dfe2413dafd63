"""The demo page in headless Chromium against the real server (the image's entry command on loopback).

Debian's /usr/bin/chromium driven by Playwright for Python; Playwright's own browser download is
never used. A screenshot of the finished page is kept in artifacts/ for a human to look at.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.container_entry import REPO, RunningServer, serve_entry_command

CHROMIUM = Path("/usr/bin/chromium")
SAMPLES_DIR = REPO / "service" / "static" / "samples"
ARTIFACTS = REPO / "artifacts"
RESULT_TIMEOUT_MS = 180_000  # one CPU inference on a shared 2-core machine, with margin
RESULT_OR_ERROR_SHOWN = (
    "document.getElementById('status').textContent.startsWith('Done') || !document.getElementById('error').hidden"
)
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _require(condition: bool, message: str) -> None:
    """Skip with the reason on a developer machine; fail in CI, which installs everything."""
    if condition:
        return
    if os.environ.get("CI"):
        pytest.fail(message + " (CI installs it with scripts/ci_system_deps)")
    pytest.skip(message + "; run scripts/ci_system_deps")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningServer]:
    _require(CHROMIUM.exists(), f"{CHROMIUM} is not installed (Debian packages chromium, chromium-driver)")
    with serve_entry_command(tmp_path_factory.mktemp("browser-server")) as running:
        yield running


@pytest.fixture()
def page(server: RunningServer, tmp_path: Path) -> Iterator[object]:
    with open_page(server, tmp_path) as browser_page:
        yield browser_page


@contextlib.contextmanager
def open_page(server: RunningServer, tmp_path: Path) -> Iterator[object]:
    """A fresh Chromium profile and page that records console errors, foreign and failed requests."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _require(False, "playwright for Python is not installed (pip install playwright)")
    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"),  # a fresh user-data dir per test
            executable_path=str(CHROMIUM),
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 1400},
        )
        try:
            browser_page = context.new_page()
            browser_page.set_default_timeout(30_000)
            browser_page.console_errors = []  # type: ignore[attr-defined]
            browser_page.foreign_requests = []  # type: ignore[attr-defined]
            browser_page.failed_responses = []  # type: ignore[attr-defined]
            browser_page.on(
                "console",
                lambda message: message.type == "error" and browser_page.console_errors.append(message.text),
            )

            def note_request(request: object) -> None:
                url = request.url  # type: ignore[attr-defined]
                if not url.startswith((server.base_url + "/", "data:", "blob:")):
                    browser_page.foreign_requests.append(url)

            browser_page.on("request", note_request)
            browser_page.on(
                "response",
                lambda response: (
                    response.status >= 400 and browser_page.failed_responses.append(f"{response.status} {response.url}")
                ),
            )
            yield browser_page
        finally:
            context.close()


def _sample_paths() -> list[Path]:
    paths = sorted(p for p in SAMPLES_DIR.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    assert paths, f"no sample frames in {SAMPLES_DIR}; run scripts/make_samples"
    return paths


def _natural_size(page, selector: str) -> tuple[int, int]:
    return tuple(page.eval_on_selector(selector, "img => [img.naturalWidth, img.naturalHeight]"))


def _tab_to(page, element_id: str, max_presses: int = 60) -> None:
    """Move focus with the Tab key only, as a keyboard user would, until ``element_id`` has it."""
    for _ in range(max_presses):
        page.keyboard.press("Tab")
        if page.evaluate("document.activeElement && document.activeElement.id") == element_id:
            return
    raise AssertionError(f"#{element_id} cannot be reached with the Tab key")


def test_upload_a_sample_and_see_the_completion(page, server: RunningServer) -> None:
    sample = _sample_paths()[0]
    page.goto(server.base_url + "/")
    page.wait_for_function("document.querySelectorAll('#sample-select option').length > 1")
    page.wait_for_function("!document.getElementById('model-info').textContent.startsWith('Loading')")
    assert "Serving" in page.inner_text("#model-info")

    page.set_input_files("#image-file", str(sample))
    assert sample.name in page.inner_text("#selected-source")
    page.click("#complete-button")
    page.wait_for_function(RESULT_OR_ERROR_SHOWN, timeout=RESULT_TIMEOUT_MS)
    assert page.is_hidden("#error"), page.inner_text("#error")
    assert page.is_visible("#results")

    from PIL import Image

    with Image.open(sample) as image:
        size = image.size
    for selector in ("#input-image", "#completed-image", "#overlay-base", "#label-image", "#confidence-image"):
        assert _natural_size(page, selector) == size, selector

    metrics = dict(
        page.eval_on_selector_all(
            "#metrics dt", "terms => terms.map(dt => [dt.textContent, dt.nextElementSibling.textContent])"
        )
    )
    for term in ("Decode", "Queue wait", "Inference", "Encode", "Total (server)"):
        assert re.fullmatch(r"\d+\.\d ms", metrics.get(term, "")), f"{term}: {metrics}"
    assert int(metrics["Batch size"]) >= 1, metrics
    assert re.fullmatch(r"\d+(\.\d+)? %", metrics["Blind area"]), metrics
    assert metrics["Runtime"].split(" · ")[0] in ("torch", "onnxruntime", "openvino"), metrics

    legend_rows = page.eval_on_selector_all(
        "#legend tbody tr", "rows => rows.map(r => [r.cells[1].textContent, r.cells[0].firstChild.style.background])"
    )
    assert legend_rows, "the class legend is empty"
    assert all(color for _, color in legend_rows), f"legend rows without a palette colour: {legend_rows}"
    circle = page.eval_on_selector(".fov-overlay circle", "c => Number(c.getAttribute('r'))")
    assert circle > 0, "the FoV circle was not drawn"

    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "browser-demo.png"), full_page=True)

    # Keyboard only: reach the opacity slider with Tab, lower it with the arrow keys.
    _tab_to(page, "overlay-opacity")
    before = float(page.eval_on_selector("#label-image", "img => getComputedStyle(img).opacity"))
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("ArrowLeft")
    after = float(page.eval_on_selector("#label-image", "img => getComputedStyle(img).opacity"))
    assert after == pytest.approx(before - 0.10), (before, after)
    assert page.inner_text("#overlay-opacity-value") == f"{round(after * 100)} %"

    # ...and hide the FoV circle with the space bar.
    _tab_to(page, "show-fov")
    page.keyboard.press("Space")
    assert page.eval_on_selector(".fov-overlay", "svg => getComputedStyle(svg).display") == "none"

    assert not page.foreign_requests, f"the page reached outside the service: {page.foreign_requests}"
    assert not page.failed_responses, f"requests that failed: {page.failed_responses}"
    assert not page.console_errors, f"console errors: {page.console_errors}"


def test_pick_a_sample_with_the_keyboard_only(page, server: RunningServer) -> None:
    page.goto(server.base_url + "/")
    page.wait_for_function("document.querySelectorAll('#sample-select option').length > 1")
    _tab_to(page, "sample-select")
    page.keyboard.press("ArrowDown")  # the first real sample, below the placeholder
    chosen = page.eval_on_selector("#sample-select", "s => s.selectedOptions[0].dataset.name")
    assert chosen and chosen in page.inner_text("#selected-source")
    _tab_to(page, "complete-button")
    page.keyboard.press("Enter")
    page.wait_for_function(RESULT_OR_ERROR_SHOWN, timeout=RESULT_TIMEOUT_MS)
    assert page.is_hidden("#error"), page.inner_text("#error")
    assert chosen in page.inner_text("#status")
    assert _natural_size(page, "#completed-image")[0] > 0
    # Bundled samples carry their ground truth, which the page sends by default: quality is shown.
    metrics = page.inner_text("#metrics")
    assert re.search(r"PSNR, whole image\s+\d+\.\d+ dB", metrics), metrics
    miou = re.search(r"mIoU, whole image\s+(\d+\.\d) %", metrics)
    assert miou and 0.0 <= float(miou.group(1)) <= 100.0, metrics
    assert re.search(r"SSIM, beyond FoV\s+-?\d\.\d{4}", metrics), metrics
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "browser-demo-sample-with-truth.png"), full_page=True)


def test_a_file_that_is_not_an_image_gets_a_clear_message(page, server: RunningServer) -> None:
    page.goto(server.base_url + "/")
    page.click("#complete-button")  # nothing chosen yet: the page says what to do, no request is sent
    assert "Choose a frame first" in page.inner_text("#error")

    page.set_input_files(
        "#image-file", files=[{"name": "notes.txt", "mimeType": "text/plain", "buffer": b"this is not an image"}]
    )
    page.click("#complete-button")
    page.wait_for_selector("#error:not([hidden])", timeout=RESULT_TIMEOUT_MS)
    message = page.inner_text("#error")
    assert "could not use this input" in message and "HTTP 4" in message, message
    assert page.is_hidden("#results")


def test_a_server_with_an_api_key_asks_for_it_and_completes_with_it(tmp_path: Path) -> None:
    _require(CHROMIUM.exists(), f"{CHROMIUM} is not installed (Debian packages chromium, chromium-driver)")
    key = "browser-test-key-0123"
    (tmp_path / "keyed").mkdir()
    with (
        serve_entry_command(tmp_path / "keyed", {"FISHDREAMER_API_KEY": key}) as keyed,
        open_page(keyed, tmp_path) as page,
    ):
        page.goto(keyed.base_url + "/")
        page.wait_for_function("!document.getElementById('model-info').textContent.startsWith('Loading')")
        assert "requires an API key" in page.inner_text("#model-info")
        assert page.is_visible("#api-key")  # the 401 revealed the field

        page.wait_for_function("document.querySelectorAll('#sample-select option').length > 1")
        page.select_option("#sample-select", index=1)
        page.fill("#api-key", "wrong-key")
        page.click("#complete-button")
        page.wait_for_function("!document.getElementById('error').hidden", timeout=RESULT_TIMEOUT_MS)
        assert "API key was refused" in page.inner_text("#error")

        page.fill("#api-key", key)
        page.dispatch_event("#api-key", "change")
        page.wait_for_function("document.getElementById('model-info').textContent.startsWith('Serving')")
        page.click("#complete-button")
        page.wait_for_function(RESULT_OR_ERROR_SHOWN, timeout=RESULT_TIMEOUT_MS)
        assert page.is_hidden("#error"), page.inner_text("#error")
        assert page.is_visible("#results")
        legend_colors = page.eval_on_selector_all(
            "#legend tbody tr", "rows => rows.map(r => r.cells[0].firstChild.style.background)"
        )
        assert legend_colors and all(legend_colors), legend_colors  # /v1/model was read with the key
        assert not page.foreign_requests, page.foreign_requests
        assert {entry.split()[0] for entry in page.failed_responses} == {"401"}, page.failed_responses
