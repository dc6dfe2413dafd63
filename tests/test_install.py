"""What a new user's `make run` installs, and from where: PyPI plus PyTorch's CPU index, never this machine's paths.

The fresh-venv tests build real venvs (minutes on 2 cores), so they are marked slow.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parent.parent
TORCH_CPU_INDEX = "https://download.pytorch.org/whl/cpu"
LOCAL_TORCH = Path("/opt/wheels/torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl")  # this machine's copy


def make_dry_run(target: str, **variables: str) -> str:
    """The commands `make TARGET` would run on a machine with no venv yet (nothing is executed)."""
    overrides = [f"{name}={value}" for name, value in {"VENV": "/nonexistent/venv", **variables}.items()]
    done = subprocess.run(
        ["make", "-n", "-B", target, *overrides], cwd=REPO, capture_output=True, text=True, check=True
    )
    return done.stdout


def test_pylock_names_only_urls_any_machine_can_fetch() -> None:
    pylock = tomllib.loads((REPO / "pylock.toml").read_text())
    urls = [
        file["url"]
        for package in pylock["packages"]
        for file in [*package.get("wheels", []), *([package["sdist"]] if "sdist" in package else [])]
    ]
    assert urls
    local = [url for url in urls if not url.startswith("https://")]
    assert not local, f"pylock.toml names files only this machine has: {local}"
    torch = [url for url in urls if "/torch-" in url]
    assert torch and all(url.startswith(TORCH_CPU_INDEX + "/") for url in torch), torch


def test_make_run_installs_the_runtime_lock_not_the_dev_lock() -> None:
    commands = make_dry_run("run")
    assert "requirements/cpu.lock" in commands
    assert "requirements/dev.lock" not in commands, "make run must not install the 2.9 GB test environment"
    assert "fishdreamer serve" in commands


def test_every_install_path_names_the_pytorch_cpu_index() -> None:
    for target in ("run", "venv"):
        assert f"TORCH_INDEX={TORCH_CPU_INDEX}" in make_dry_run(target), target
    assert TORCH_CPU_INDEX in (REPO / "scripts" / "install_locked").read_text()
    assert TORCH_CPU_INDEX in (REPO / "Dockerfile").read_text()


@contextmanager
def silent_index() -> Iterator[tuple[str, list[float]]]:
    """An index URL whose server accepts connections and never answers (an unreachable, hanging index)."""
    server = socket.create_server(("127.0.0.1", 0))
    accepted: list[float] = []
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            accepted.append(time.monotonic())
            held.append(conn)

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.getsockname()[1]}/simple", accepted
    finally:
        stop.set()
        thread.join(timeout=2)
        for conn in held:
            conn.close()
        server.close()


def _install(venv: Path, lock: Path, index: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", str(REPO / "scripts" / "install_locked"), str(venv), str(lock)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "TORCH_INDEX": index, **env},
    )


@pytest.mark.slow
def test_a_torch_missing_locally_is_fetched_from_the_index_with_a_bounded_wait(tmp_path: Path) -> None:
    lock = tmp_path / "torch-only.lock"
    lock.write_text("torch==0.0.1+cpu \\\n    --hash=sha256:" + "0" * 64 + "\n")  # on no disk: pip must ask the index
    with silent_index() as (index, accepted):
        started = time.monotonic()
        done = _install(tmp_path / "venv", lock, index, TORCH_INDEX_TIMEOUT="2")
        elapsed = time.monotonic() - started
    assert done.returncode != 0
    assert f"torch from {index}" in done.stdout, done.stdout
    assert accepted, "the index was never asked"
    assert elapsed < 60, f"an index that never answers held the install {elapsed:.0f} s"


@pytest.mark.slow
def test_make_runtime_venv_in_a_fresh_venv_with_a_hanging_torch_index(tmp_path: Path) -> None:
    """The runtime lock alone, into a new venv; the local torch wheel means the (hanging) index is never asked."""
    if not LOCAL_TORCH.is_file():
        pytest.skip(f"{LOCAL_TORCH} is not on this machine: the install would download torch")
    venv = tmp_path / "venv"
    with silent_index() as (index, accepted):
        done = subprocess.run(
            ["make", f"VENV={venv}", f"TORCH_INDEX={index}", "runtime-venv"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=1200,
        )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    assert "or from a local wheel (pip's find-links); no index asked" in done.stdout, done.stdout
    assert not accepted, "pip asked the torch index although the wheel was local"
    help_text = subprocess.run(
        [str(venv / "bin" / "fishdreamer"), "serve", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "--http-port" in help_text
    installed = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "list", "--format=freeze"], capture_output=True, text=True
    ).stdout.lower()
    for dev_only in ("pytest==", "ray==", "playwright==", "pandas==", "kubernetes-validate=="):
        assert not re.search(rf"^{re.escape(dev_only)}", installed, re.MULTILINE), f"{dev_only} in the runtime venv"
    shutil.rmtree(venv)
