"""The dependency lock is the only source of versions: it agrees with pyproject.toml, the venv and the stubs.

A dependency added to pyproject.toml without `make lock` (or a lock edited by hand) fails here, not on the
next fresh machine.
"""

from __future__ import annotations

import re
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parent.parent
LOCKS = REPO / "requirements"
PROJECT = "fishdreamer-serving"
CLIENT = "fishdreamer-client"  # client/ in this repository: installed from there, never pinned (scripts/lock)
MARKER_ENV = {"python_version": "3.11", "sys_platform": "linux", "platform_machine": "x86_64"}
GRPC_FAMILY = ("grpcio", "grpcio-tools", "grpcio-health-checking", "grpcio-reflection")


def parse_lock(path: Path) -> dict[str, tuple[str, list[str], list[str]]]:
    """name -> (version, hashes, the `# via` names) of every pinned package in a uv-compiled lock."""
    pins: dict[str, tuple[str, list[str], list[str]]] = {}
    current = None
    for line in path.read_text().splitlines():
        pin = re.match(r"^([A-Za-z0-9._-]+)==(\S+)", line)
        if pin:
            current = canonicalize_name(pin.group(1))
            pins[current] = (pin.group(2), [], [])
        elif current and (digest := re.search(r"--hash=sha256:([0-9a-f]{64})", line)):
            pins[current][1].append(digest.group(1))
        elif current and (via := re.match(r"^\s+#\s+(?:via\s+)?([A-Za-z0-9._-]+)(?: \(|$)", line)):
            pins[current][2].append(canonicalize_name(via.group(1)))
    return pins


def pyproject_requirements() -> dict[str, list[Requirement]]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    groups = {"": project["dependencies"], **project["optional-dependencies"]}
    return {group: [Requirement(text) for text in texts] for group, texts in groups.items()}


def applies(req: Requirement, extra: str = "") -> bool:
    return req.marker is None or req.marker.evaluate({**MARKER_ENV, "extra": extra})


@pytest.fixture(scope="module")
def dev_lock() -> dict[str, tuple[str, list[str], list[str]]]:
    return parse_lock(LOCKS / "dev.lock")


def test_every_pyproject_requirement_is_pinned_in_the_lock_within_its_range(dev_lock) -> None:
    problems = []
    for group, requirements in pyproject_requirements().items():
        for req in requirements:
            name = canonicalize_name(req.name)
            if name in (PROJECT, CLIENT) or not applies(req, group):
                continue
            if name not in dev_lock:
                problems.append(f"{req} ([{group or 'runtime'}]) is not in requirements/dev.lock")
            elif not req.specifier.contains(Version(dev_lock[name][0]), prereleases=True):
                problems.append(f"{req} does not admit the locked {name}=={dev_lock[name][0]}")
    assert not problems, "run `make lock`:\n" + "\n".join(problems)


def test_every_direct_dependency_in_the_lock_is_still_in_pyproject(dev_lock) -> None:
    declared = {
        canonicalize_name(req.name)
        for group, reqs in pyproject_requirements().items()
        for req in reqs
        if applies(req, group)
    } - {PROJECT, CLIENT}
    direct = {name for name, (_, _, via) in dev_lock.items() if PROJECT in via}
    stale = sorted(direct - declared)
    assert not stale, f"the lock pins direct deps that pyproject no longer asks for; run `make lock`: {stale}"
    assert not declared - direct, f"pyproject deps the lock does not list as direct: {sorted(declared - direct)}"


@pytest.mark.parametrize("lock", ["dev.lock", "cpu.lock", "cuda.lock", "build.lock", "client.lock"])
def test_every_pin_is_exact_and_hashed(lock: str) -> None:
    pins = parse_lock(LOCKS / lock)
    assert pins, f"{lock} pins nothing"
    unhashed = sorted(name for name, (_, hashes, _) in pins.items() if not hashes)
    assert not unhashed, f"{lock}: pins without --hash: {unhashed}"


def test_the_cpu_image_lock_has_the_dev_lock_versions(dev_lock) -> None:
    cpu = parse_lock(LOCKS / "cpu.lock")
    differ = {
        name: (version, dev_lock.get(name, ("absent",))[0])
        for name, (version, _, _) in cpu.items()
        if dev_lock.get(name, ("absent",))[0] != version
    }
    assert not differ, f"cpu.lock vs dev.lock (image vs tests): {differ}"
    assert cpu["torch"][0] == "2.13.0+cpu"


def test_the_cuda_lock_swaps_torch_and_onnxruntime_only() -> None:
    cuda = parse_lock(LOCKS / "cuda.lock")
    assert cuda["torch"][0] == "2.13.0" and "onnxruntime" not in cuda and "onnxruntime-gpu" in cuda


def test_the_grpc_family_is_one_release_and_the_stubs_were_made_by_it(dev_lock) -> None:
    versions = {name: dev_lock[name][0] for name in GRPC_FAMILY}
    assert len(set(versions.values())) == 1, f"grpc packages must share one release: {versions}"
    stubs = (REPO / "client" / "fishdreamer_client" / "grpc_gen" / "fishdreamer_pb2_grpc.py").read_text()
    generated = re.search(r"GRPC_GENERATED_VERSION = '([^']+)'", stubs)
    assert generated and generated.group(1) == versions["grpcio-tools"], "run `make proto` with the locked grpcio-tools"


def test_the_running_venv_is_the_lock(dev_lock) -> None:
    """What the tests run on is what the lock says (catches a venv built some other way)."""
    off = {}
    for name, (version, _, _) in dev_lock.items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            off[name] = (version, "not installed")
            continue
        if Version(installed) != Version(version):
            off[name] = (version, installed)
    assert not off, f"venv differs from requirements/dev.lock (rebuild with `make clean venv`): {off}"


def test_the_dockerfile_installs_from_the_locks_only() -> None:
    text = (REPO / "Dockerfile").read_text()
    installs = re.findall(r"pip install[^\n]*(?:\\\n[^\n]*)*", text)
    assert installs, "the Dockerfile installs nothing"
    for command in installs:
        assert "--no-deps" in command, f"resolves at build time: {command}"
        if "-r " in command:
            assert "--require-hashes" in command and "${VARIANT}.lock" in command


def test_the_pep751_lock_pins_what_dev_lock_pins(dev_lock):
    # pylock.toml is dev.lock's environment for tools that read the standard format: a drift between the
    # two (one regenerated by hand, the other not) would give two answers to "what does make test install".
    pylock = tomllib.loads((REPO / "pylock.toml").read_text())
    assert pylock["lock-version"] == "1.0"
    pinned = {canonicalize_name(p["name"]): p for p in pylock["packages"]}
    assert {name: p["version"] for name, p in pinned.items()} == {name: pin[0] for name, pin in dev_lock.items()}
    for name, package in pinned.items():
        files = [*package.get("wheels", []), *([package["sdist"]] if "sdist" in package else [])]
        assert files, f"{name}: no file to install"
        for file in files:
            assert file["hashes"]["sha256"] in dev_lock[name][1], f"{name}: {file.get('url')} not hashed in dev.lock"
