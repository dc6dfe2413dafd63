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
    parts = ("Observed (kept as sent)", "Painted by the model", "Painted by the classical fill")
    shares = [float(re.fullmatch(r"(\d+(?:\.\d+)?) %", metrics[part]).group(1)) for part in parts]
    assert sum(shares) == pytest.approx(100, abs=0.2) and shares[0] < 100, metrics  # every pixel accounted for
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


# ---- what a new user meets (issue 23) ---------------------------------------------------------------------------
def _complete_a_sample(page, server: RunningServer) -> None:
    page.goto(server.base_url + "/")
    page.wait_for_function("document.querySelectorAll('#sample-select option').length > 1")
    page.select_option("#sample-select", index=1)
    page.click("#complete-button")
    page.wait_for_function(RESULT_OR_ERROR_SHOWN, timeout=RESULT_TIMEOUT_MS)
    assert page.is_hidden("#error"), page.inner_text("#error")


def _sideways_overflow(page) -> int:
    return page.evaluate("document.documentElement.scrollWidth - document.documentElement.clientWidth")


def test_the_server_log_says_where_the_demo_page_is(server: RunningServer) -> None:
    log = server.log_path.read_text()
    assert f"demo page {server.base_url}/" in log, log[-3000:]
    assert f"API docs {server.base_url}/docs" in log


def test_a_server_without_a_key_shows_no_key_field(page, server: RunningServer) -> None:
    page.goto(server.base_url + "/")
    page.wait_for_function("document.getElementById('model-info').textContent.startsWith('Serving')")
    assert page.is_hidden("#api-key-field"), "the page asks for a key the server does not want"
    assert "requires an API key" not in page.inner_text("body")


def test_an_error_clears_the_previous_result(page, server: RunningServer) -> None:
    _complete_a_sample(page, server)
    assert page.is_visible("#completed-image")
    page.set_input_files("#image-file", files=[{"name": "notimg.txt", "mimeType": "text/plain", "buffer": b"no"}])
    page.click("#complete-button")
    page.wait_for_selector("#error:not([hidden])", timeout=RESULT_TIMEOUT_MS)
    assert page.is_hidden("#results"), "the previous frame's result still shows under the error"
    assert page.get_attribute("#completed-image", "src") is None


def test_a_phone_wide_page_does_not_scroll_sideways(page, server: RunningServer) -> None:
    page.set_viewport_size({"width": 390, "height": 844})
    page.goto(server.base_url + "/")
    page.wait_for_function("document.querySelectorAll('#sample-select option').length > 1")
    assert _sideways_overflow(page) <= 0, "before a result"
    _complete_a_sample(page, server)
    assert _sideways_overflow(page) <= 0, "with a result"


def test_results_are_large_and_can_be_downloaded(page, server: RunningServer) -> None:
    _complete_a_sample(page, server)
    width = page.eval_on_selector("#completed-image", "img => img.getBoundingClientRect().width")
    assert width >= 400, f"the completed image is shown {width:.0f} px wide in a 1280 px window"
    stem = page.eval_on_selector("#sample-select", "s => s.selectedOptions[0].dataset.name").rsplit(".", 1)[0]
    for link, name in (
        ("#download-completed", f"{stem}_completed.png"),
        ("#download-label-color", f"{stem}_label_color.png"),
        ("#download-label", f"{stem}_label.png"),
        ("#download-confidence", f"{stem}_confidence.png"),
    ):
        assert page.is_visible(link), link
        assert page.get_attribute(link, "download") == name, link
        assert page.get_attribute(link, "href").startswith("data:image/png;base64,"), link
    with page.expect_download() as download:
        page.click("#download-completed")
    assert download.value.suggested_filename == f"{stem}_completed.png"


COUNT_PIXELS = """img => {
  const canvas = document.createElement('canvas');
  canvas.width = img.naturalWidth; canvas.height = img.naturalHeight;
  const context = canvas.getContext('2d');
  context.drawImage(img, 0, 0);
  const data = context.getImageData(0, 0, canvas.width, canvas.height).data;
  let black = 0, checker = 0;
  for (let i = 0; i < data.length; i += 4) {
    const grey = data[i] === data[i + 1] && data[i + 1] === data[i + 2];
    if (grey && data[i] === 0) black++;
    if (grey && (data[i] === 255 || data[i] === 190)) checker++;  // the page's void checkerboard
  }
  return [black, checker];
}"""


@pytest.fixture(scope="module")
def void_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningServer]:
    """The server on the default's weights with their learned void kept (blend.json ``void_beyond_fov`` true, as
    weights calibrated before that rule have it): the segmentation then has void corners for the page to draw."""
    import json

    from model.blend import BLEND_FILE
    from model.weights import EMBEDDED_DEFAULT, TENSORS_FILE

    _require(CHROMIUM.exists(), f"{CHROMIUM} is not installed (Debian packages chromium, chromium-driver)")
    if not (EMBEDDED_DEFAULT / TENSORS_FILE).is_file():
        pytest.skip(f"{EMBEDDED_DEFAULT} has no weights yet: the learned void is theirs")
    assert (EMBEDDED_DEFAULT / BLEND_FILE).is_file(), f"{EMBEDDED_DEFAULT} has no {BLEND_FILE}"
    folder = tmp_path_factory.mktemp("void-server")
    weights = folder / "weights"
    weights.mkdir()
    for path in EMBEDDED_DEFAULT.iterdir():
        if path.is_file() and path.name != BLEND_FILE:
            (weights / path.name).symlink_to(path)
    blend = json.loads((EMBEDDED_DEFAULT / BLEND_FILE).read_text())
    (weights / BLEND_FILE).write_text(json.dumps({**blend, "void_beyond_fov": True}))
    with serve_entry_command(folder, {"FISHDREAMER_WEIGHTS": str(weights)}) as running:
        yield running


def test_void_is_not_drawn_black_like_the_border(void_server: RunningServer, tmp_path: Path) -> None:
    with open_page(void_server, tmp_path) as page:
        page.goto(void_server.base_url + "/")
        page.set_input_files("#image-file", files=[str(_sample_paths()[0])])
        page.click("#complete-button")
        page.wait_for_function(RESULT_OR_ERROR_SHOWN, timeout=RESULT_TIMEOUT_MS)
        assert page.is_hidden("#error"), page.inner_text("#error")
        black_served, _ = page.eval_on_selector(
            "#download-label-color",
            "a => new Promise(ok => { const img = new Image(); img.onload = () => ok(img); img.src = a.href; })"
            ".then(img => (" + COUNT_PIXELS + ")(img))",
        )
        assert black_served > 0, "precondition: the service's segmentation has void (black) pixels"
        black, checker = page.eval_on_selector("#label-image", COUNT_PIXELS)
        assert black == 0 and checker == black_served, (black, checker, black_served)
        legend = dict(
            page.eval_on_selector_all(
                "#legend tbody tr",
                "rows => rows.map(r => [r.cells[1].textContent, r.cells[0].firstChild.style.background])",
            )
        )
        # a void row of the legend, when there is one, gets the checkerboard swatch too; the caption keys it
        assert "void" not in legend or "conic-gradient" in legend["void"], legend
        assert "checkered" in page.inner_text("#results figcaption >> nth=2")


def _plain_photo() -> dict:
    import io

    import numpy as np
    from PIL import Image

    pixels = np.random.default_rng(0).integers(60, 255, size=(240, 320, 3), dtype=np.uint8)  # bright to the edges
    photo = io.BytesIO()
    Image.fromarray(pixels).save(photo, format="PNG")
    return {"name": "photo.png", "mimeType": "image/png", "buffer": photo.getvalue()}


def test_a_plain_photo_is_refused_when_the_page_asks_for_a_fisheye_border(page, server: RunningServer) -> None:
    page.goto(server.base_url + "/")
    page.set_input_files("#image-file", files=[_plain_photo()])
    page.check("#require-fov")
    page.click("#complete-button")
    page.wait_for_selector("#error:not([hidden])", timeout=RESULT_TIMEOUT_MS)
    message = page.inner_text("#error")
    assert "HTTP 422, fov_not_found" in message and "no fisheye border was found" in message, message
    assert page.is_hidden("#results")


def test_a_plain_photo_is_said_to_have_no_fisheye_border(page, server: RunningServer) -> None:
    page.goto(server.base_url + "/")
    page.set_input_files("#image-file", files=[_plain_photo()])
    page.click("#complete-button")
    page.wait_for_function(RESULT_OR_ERROR_SHOWN, timeout=RESULT_TIMEOUT_MS)
    assert page.is_hidden("#error"), page.inner_text("#error")
    assert "no fisheye border found" in page.inner_text("#status")
    assert page.is_visible("#warning") and "fov_source: fallback" in page.inner_text("#warning")


def test_the_api_docs_load_without_a_cdn(page, server: RunningServer) -> None:
    page.goto(server.base_url + "/docs")
    page.wait_for_selector(".swagger-ui .info .title", timeout=30_000)
    assert "FishDreamer Serving" in page.inner_text(".swagger-ui .info .title")
    assert page.locator(".opblock-summary-path", has_text="/complete").count() >= 1
    assert not page.foreign_requests, f"/docs reached outside the service: {page.foreign_requests}"
    assert not page.failed_responses, page.failed_responses
