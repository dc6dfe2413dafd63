"""Regenerate docs/images/demo.jpg: the demo page's result panel, as the service serves it now.

    .venv/bin/python scripts/make_screenshot.py        # needs Debian's chromium (/usr/bin/chromium)

It starts ``fishdreamer serve`` on the embedded default weights (HTTP on a free 127.0.0.1 port, no gRPC),
sends the page's first sample from headless Chromium, and keeps the result panel at 825 px wide as a JPEG.
"""

from __future__ import annotations

import io
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
from PIL import Image
from playwright.sync_api import sync_playwright

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "images" / "demo.jpg"
SAMPLE = sorted((REPO / "service" / "static" / "samples").glob("*.jpg"))[0]
WIDTH = 825  # px of the README's picture
DONE = "document.getElementById('status').textContent.startsWith('Done') || !document.getElementById('error').hidden"


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def wait_ready(base: str, server: subprocess.Popen, timeout_s: float = 180.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise SystemExit(f"the server exited with {server.returncode}")
        try:
            if httpx.get(base + "/readyz", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise SystemExit(f"the server was not ready within {timeout_s:.0f} s")


def main() -> None:
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    command = [sys.executable, "-m", "service.cli", "serve", "--http-host", "127.0.0.1", "--http-port", str(port)]
    server = subprocess.Popen([*command, "--grpc-port", "0"], cwd=REPO)
    try:
        wait_ready(base, server)
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto(base + "/")
            page.wait_for_function("!document.getElementById('model-info').textContent.startsWith('Loading')")
            page.set_input_files("#image-file", str(SAMPLE))
            page.click("#complete-button")
            page.wait_for_function(DONE, timeout=120_000)
            if page.is_visible("#error"):
                raise SystemExit(f"the page shows an error: {page.inner_text('#error')}")
            shot = page.locator("#results").screenshot()
            browser.close()
    finally:
        server.terminate()
        server.wait(timeout=30)
    panel = Image.open(io.BytesIO(shot)).convert("RGB")
    panel = panel.resize((WIDTH, round(panel.height * WIDTH / panel.width)), Image.LANCZOS)
    panel.save(OUT, quality=80, optimize=True)
    print(f"{OUT.relative_to(REPO)}: {panel.width}x{panel.height}, {OUT.stat().st_size // 1024} KB from {SAMPLE.name}")


if __name__ == "__main__":
    main()
