"""The tree shows the architecture: rooms that import in one direction only, and no import circle anywhere.

Read from the sources (every import, those inside functions included), not from a running process.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("model", "service")
OTHER_ROOMS = ("service.http", "service.grpc", "service.batch", "service.cli")
TRANSPORT_LIBRARIES = {"grpc", "grpc_health", "grpc_reflection", "fastapi", "fastapi_offline", "starlette", "uvicorn"}


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for package in PACKAGES for path in (REPO / package).rglob("*.py")}


def imports_of(module: str) -> set[str]:
    """Every module (of ours, or a library's top level) that ``module`` imports, anywhere in its body."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module, *(f"{node.module}.{alias.name}" for alias in node.names)]
        else:
            continue
        for name in names:
            found.add(name if name in MODULES else name.split(".")[0])
    return found - {module}


def our_imports(module: str) -> set[str]:
    # a package and its own modules are not a circle: `service.core` is just the room's docstring
    return {
        name
        for name in imports_of(module)
        if name in MODULES and not module.startswith(name + ".") and not name.startswith(module + ".")
    }


def test_no_import_circle_in_model_or_service():
    graph = {module: our_imports(module) for module in MODULES}
    circles = []
    for start in graph:
        stack = [(start, [start])]
        seen = set()
        while stack:
            current, path = stack.pop()
            for following in graph[current]:
                if following == start:
                    circles.append(" -> ".join([*path, start]))
                elif following not in seen:
                    seen.add(following)
                    stack.append((following, [*path, following]))
    assert not circles, "import circles:\n" + "\n".join(sorted(set(circles)))


@pytest.mark.parametrize("room", ["service.http", "service.grpc"])
def test_a_transport_imports_nothing_of_the_other(room):
    other = "service.grpc" if room == "service.http" else "service.http"
    crossing = {
        f"{module} -> {name}"
        for module in MODULES
        if module.startswith(room + ".")
        for name in our_imports(module)
        if name.startswith(other)
    }
    assert not crossing, crossing


def test_the_core_imports_no_transport_and_no_other_room():
    crossing = {
        f"{module} -> {name}"
        for module in MODULES
        if module.startswith("service.core.")
        for name in imports_of(module)
        if name in TRANSPORT_LIBRARIES or name.startswith(OTHER_ROOMS)
    }
    assert not crossing, crossing


def test_model_never_imports_service():
    crossing = {
        f"{module} -> {name}"
        for module in MODULES
        if module.startswith("model")
        for name in imports_of(module)
        if name.startswith("service")
    }
    assert not crossing, crossing
