"""The container's contract, read from the Dockerfile itself, and its entry command run as a process.

The container tests and the browser test both start the server with exactly the image's
ENTRYPOINT + CMD, so the command the image runs is the command the test suite exercises. Inside the
image it binds 0.0.0.0 on the default ports; here the same variables point it at loopback and at
free ports, which is how ``docker run -e`` would change them too.
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import signal
import socket
import ssl
import subprocess
import sys
import time
import urllib.error
import urllib.request
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
DOCKERFILE = REPO / "Dockerfile"
COMPOSE_FILE = REPO / "docker" / "docker-compose.yml"

# The command README and the tests document; the Dockerfile must run exactly this.
SERVE_COMMAND = ["fishdreamer", "serve"]
READY_TIMEOUT_S = 240.0  # weights load + warm-up on 2 shared CPU cores


@dataclass
class Stage:
    """One FROM ... AS name block of a multi-stage Dockerfile, with its instructions in order."""

    name: str
    parent: str
    instructions: list[tuple[str, str]] = field(default_factory=list)

    def all(self, keyword: str) -> list[str]:
        return [args for kw, args in self.instructions if kw == keyword]

    def last(self, keyword: str) -> str | None:
        found = self.all(keyword)
        return found[-1] if found else None


def dockerfile_instructions(text: str) -> list[tuple[str, str]]:
    """(KEYWORD, arguments) pairs; comments dropped and backslash continuations joined."""
    instructions: list[tuple[str, str]] = []
    pending = ""
    for raw_line in text.splitlines():
        line = raw_line.strip()
        if line.startswith("#") or (not line and not pending):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line = (pending + line).strip()
        pending = ""
        if not line:
            continue
        keyword, _, args = line.partition(" ")
        instructions.append((keyword.upper(), args.strip()))
    return instructions


def dockerfile_stages(text: str = "") -> list[Stage]:
    text = text or DOCKERFILE.read_text()
    stages: list[Stage] = []
    for keyword, args in dockerfile_instructions(text):
        if keyword == "FROM":
            words = args.split()
            name = words[2] if len(words) >= 3 and words[1].upper() == "AS" else f"stage{len(stages)}"
            stages.append(Stage(name=name, parent=words[0]))
        elif stages:
            stages[-1].instructions.append((keyword, args))
    return stages


def final_stage_chain(stages: list[Stage]) -> list[Stage]:
    """The image's last stage and the stages it builds on, oldest first (``FROM base AS runtime``)."""
    by_name = {stage.name: stage for stage in stages}
    chain = [stages[-1]]
    while chain[-1].parent in by_name:
        chain.append(by_name[chain[-1].parent])
    return list(reversed(chain))


def exec_form(args: str) -> list[str]:
    """A JSON-array (exec form) instruction argument; shell form is refused (it would hide signals)."""
    parsed = json.loads(args)
    if not isinstance(parsed, list) or not all(isinstance(word, str) for word in parsed):
        raise ValueError(f"not an exec-form array: {args!r}")
    return parsed


def entry_command(stages: list[Stage] | None = None) -> list[str]:
    """ENTRYPOINT + CMD of the final image, as Docker would concatenate them."""
    chain = final_stage_chain(stages or dockerfile_stages())
    entrypoint = cmd = None
    for stage in chain:
        entrypoint = stage.last("ENTRYPOINT") or entrypoint
        cmd = stage.last("CMD") or cmd
    return (exec_form(entrypoint) if entrypoint else []) + (exec_form(cmd) if cmd else [])


def image_env(stages: list[Stage] | None = None) -> dict[str, str]:
    """The ENV of the final image (later stages and later lines win), ``$PATH``-style values unexpanded."""
    env: dict[str, str] = {}
    for stage in final_stage_chain(stages or dockerfile_stages()):
        for args in stage.all("ENV"):
            for word in shlex.split(args):
                key, sep, value = word.partition("=")
                if sep:
                    env[key] = value
    return env


def healthcheck_command(stages: list[Stage] | None = None) -> list[str]:
    chain = final_stage_chain(stages or dockerfile_stages())
    healthcheck = next(stage.last("HEALTHCHECK") for stage in reversed(chain) if stage.last("HEALTHCHECK"))
    _, sep, command = healthcheck.partition("CMD ")
    if not sep:
        raise ValueError(f"HEALTHCHECK has no CMD: {healthcheck!r}")
    return exec_form(command.strip())


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def venv_executable(name: str) -> str:
    """A console script of the interpreter running the tests (the project's .venv under `make test`)."""
    candidate = Path(sys.executable).parent / name
    if not candidate.exists():
        raise FileNotFoundError(f"{candidate} is missing; install the project with `pip install -e '.[dev]'`")
    return str(candidate)


@dataclass
class RunningServer:
    process: subprocess.Popen[bytes]
    http_port: int
    grpc_port: int
    env: dict[str, str]
    log_path: Path

    @property
    def base_url(self) -> str:
        scheme = "https" if self.env.get("FISHDREAMER_HTTP_TLS_CERT") else "http"
        return f"{scheme}://127.0.0.1:{self.http_port}"

    def urlopen(self, path: str, timeout: float) -> Any:
        """GET on the server, trusting its own certificate when it serves HTTPS."""
        cert = self.env.get("FISHDREAMER_HTTP_TLS_CERT")
        context = ssl.create_default_context(cafile=cert) if cert else None
        return urllib.request.urlopen(self.base_url + path, timeout=timeout, context=context)

    def log_tail(self, chars: int = 4000) -> str:
        return self.log_path.read_text(errors="replace")[-chars:]


def _wait_until_ready(server: RunningServer, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.process.poll() is not None:
            raise RuntimeError(
                f"`{' '.join(SERVE_COMMAND)}` exited with {server.process.returncode} before it was ready:\n"
                + server.log_tail()
            )
        try:
            with server.urlopen("/readyz", timeout=2) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, OSError):
            pass
        time.sleep(0.5)
    raise TimeoutError(f"not ready after {timeout_s:.0f} s:\n" + server.log_tail())


def stand_in_weights(folder: Path) -> dict[str, str]:
    """Env that points the server at seeded compact weights when the embedded default is absent.

    The image always carries the embedded default (its build fails otherwise); a checkout may not
    have it yet, and then the tests still run the real model, with untrained weights, and say so.
    """
    from model.weights import EMBEDDED_DEFAULT, TENSORS_FILE

    if os.environ.get("FISHDREAMER_WEIGHTS") or (EMBEDDED_DEFAULT / TENSORS_FILE).exists():
        return {}
    target = folder / "stand-in-weights"
    command = [venv_executable("fishdreamer"), "init-weights", "fishdreamer-compact", str(target), "--img-size", "128"]
    subprocess.run(command, check=True, capture_output=True, timeout=300)
    warnings.warn(f"{EMBEDDED_DEFAULT} has no weights yet; serving seeded untrained weights instead", stacklevel=2)
    return {"FISHDREAMER_WEIGHTS": str(target)}


@contextlib.contextmanager
def serve_entry_command(log_dir: Path, extra_env: dict[str, str] | None = None) -> Iterator[RunningServer]:
    """Run the image's entry command on loopback, wait for /readyz, stop it with SIGTERM afterwards."""
    command = entry_command()
    http_port, grpc_port = free_port(), free_port()
    env = {
        **os.environ,
        **{key: value for key, value in image_env().items() if key.startswith("FISHDREAMER_")},
        "FISHDREAMER_HTTP_HOST": "127.0.0.1",
        "FISHDREAMER_GRPC_HOST": "127.0.0.1",
        "FISHDREAMER_HTTP_PORT": str(http_port),
        "FISHDREAMER_GRPC_PORT": str(grpc_port),
        # One thread per process on a shared 2-core machine; the batch size is the image's (auto) default.
        "FISHDREAMER_TORCH_THREADS": "1",
        **stand_in_weights(log_dir),
        **(extra_env or {}),
    }
    log_path = log_dir / "server.log"
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            [venv_executable(command[0]), *command[1:]], env=env, stdout=log, stderr=subprocess.STDOUT
        )
    server = RunningServer(process, http_port, grpc_port, env, log_path)
    try:
        _wait_until_ready(server, READY_TIMEOUT_S)
        yield server
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
