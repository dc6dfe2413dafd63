"""The container files: the Dockerfile lints and matches the service, compose validates, the demo stack
is wired consistently, and the image's entry command and HEALTHCHECK work against a real server.

``docker build`` cannot run here (no daemon, no registry), so the image is checked through its
parts: hadolint on the Dockerfile, ``docker-compose config`` on the compose file, and the entry
command, environment and health check taken from the Dockerfile and run as a local process.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import urllib.parse
import urllib.request
import zipfile
from pathlib import Path

import pytest
import yaml
from prometheus_client.parser import text_string_to_metric_families

from service.core.settings import ENV_PREFIX, ServiceSettings
from tests.container_entry import (
    COMPOSE_FILE,
    DOCKERFILE,
    REPO,
    SERVE_COMMAND,
    dockerfile_stages,
    entry_command,
    final_stage_chain,
    free_port,
    healthcheck_command,
    image_env,
    serve_entry_command,
    venv_executable,
)

DOCKER_DIR = REPO / "docker"
DASHBOARD = DOCKER_DIR / "grafana" / "dashboards" / "fishdreamer.json"
DEFAULTS = {name: field.default for name, field in ServiceSettings.model_fields.items()}


def require_tool(name: str, candidates: list[Path]) -> str:
    """The tool's path; a skip with the install command when absent, a failure in CI (which installs it)."""
    for candidate in candidates:
        if candidate.exists():
            return str(candidate)
    found = shutil.which(name)
    if found:
        return found
    message = f"{name} is not installed; run scripts/ci_system_deps"
    if os.environ.get("CI"):
        pytest.fail(message + " (CI must install it)")
    pytest.skip(message)


@pytest.fixture(scope="module")
def compose_config() -> dict:
    """The compose file as docker-compose itself resolves it (anchors, defaults, paths)."""
    tool = require_tool("docker-compose", [])
    result = subprocess.run(
        [tool, "-f", str(COMPOSE_FILE), "config"], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, f"docker-compose config rejected {COMPOSE_FILE}:\n{result.stderr}"
    return yaml.safe_load(result.stdout)


# --- Dockerfile ----------------------------------------------------------------------------------
def test_hadolint_is_clean_on_the_dockerfile() -> None:
    hadolint = require_tool("hadolint", [Path(sys.executable).parent / "hadolint"])
    result = subprocess.run(
        [hadolint, "--no-color", str(DOCKERFILE)], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, f"hadolint findings:\n{result.stdout}{result.stderr}"


def test_entry_command_is_the_documented_serve_command() -> None:
    assert entry_command() == SERVE_COMMAND
    # The console script the image's venv puts on PATH.
    pyproject = (REPO / "pyproject.toml").read_text()
    assert re.search(rf'^{SERVE_COMMAND[0]} = "service\.cli:main"$', pyproject, re.MULTILINE)


def test_dockerfile_is_multi_stage_with_a_cpu_default_and_a_cuda_variant() -> None:
    text = DOCKERFILE.read_text()
    stages = dockerfile_stages(text)
    names = [stage.name for stage in stages]
    assert {"base-cpu", "base-cuda", "builder", "runtime"} <= set(names)
    assert re.search(r"^ARG VARIANT=cpu$", text, re.MULTILINE)
    assert [stage.name for stage in final_stage_chain(stages)] == ["base", "runtime"]
    runtime = stages[-1]
    assert any("--from=builder" in args for args in runtime.all("COPY")), "runtime must copy the builder's venv"
    # The CPU image finds the locked CPU torch wheel on PyTorch's CPU index; the CUDA one uses cuda.lock.
    assert "https://download.pytorch.org/whl/cpu" in text
    assert "requirements/${VARIANT}.lock" in text
    assert stages[names.index("base-cuda")].parent.startswith("${CUDA_BASE_IMAGE")


def test_the_image_locks_exist_for_both_variants() -> None:
    for variant in ("cpu", "cuda"):
        lock = (REPO / "requirements" / f"{variant}.lock").read_text()
        assert re.search(r"^torch==2\.13\.0(\+cpu)?\s", lock, re.MULTILINE), f"{variant}.lock pins no torch 2.13.0"


def test_image_runs_as_an_unprivileged_user() -> None:
    runtime = dockerfile_stages()[-1]
    user = runtime.last("USER")
    assert user is not None, "the runtime stage must set USER"
    uid = user.split(":")[0]
    assert uid.isdigit() and int(uid) != 0
    assert any(f"--uid {uid}" in args for args in runtime.all("RUN")), "USER must name the uid useradd created"


def test_exposed_ports_and_env_are_the_service_settings() -> None:
    runtime = dockerfile_stages()[-1]
    exposed = {int(word.split("/")[0]) for args in runtime.all("EXPOSE") for word in args.split()}
    assert exposed == {DEFAULTS["http_port"], DEFAULTS["grpc_port"]}
    env = image_env()
    service_env = {key: value for key, value in env.items() if key.startswith(ENV_PREFIX)}
    unknown = {key for key in service_env if key[len(ENV_PREFIX) :].lower() not in DEFAULTS}
    assert not unknown, f"ENV names that are not service settings: {sorted(unknown)}"
    assert env[ENV_PREFIX + "HTTP_PORT"] == str(DEFAULTS["http_port"])
    assert env[ENV_PREFIX + "GRPC_PORT"] == str(DEFAULTS["grpc_port"])
    assert env[ENV_PREFIX + "HTTP_HOST"] == env[ENV_PREFIX + "GRPC_HOST"] == "0.0.0.0"


def test_healthcheck_polls_readyz_without_curl() -> None:
    command = healthcheck_command()
    assert command[:2] == ["python3", "-c"]
    assert "/readyz" in command[2] and "urllib" in command[2]


def test_healthcheck_probes_https_when_the_image_serves_it(tmp_path: Path) -> None:
    from tests.service_support import self_signed

    cert, key = self_signed(tmp_path, "service")
    tls = {"FISHDREAMER_HTTP_TLS_CERT": str(cert), "FISHDREAMER_HTTP_TLS_KEY": str(key)}
    probe = [sys.executable, *healthcheck_command()[1:]]
    with serve_entry_command(tmp_path, tls) as server:
        assert server.base_url.startswith("https://")
        env = {**os.environ, "FISHDREAMER_HTTP_PORT": str(server.http_port)}
        plain = subprocess.run(probe, env=env, capture_output=True, timeout=30, check=False)
        assert plain.returncode != 0  # a plain-HTTP probe cannot see a TLS server as healthy
        secure = subprocess.run(probe, env={**env, **tls}, capture_output=True, timeout=30, check=False)
        assert secure.returncode == 0, secure.stderr.decode() + server.log_tail()


def test_dockerignore_keeps_what_the_build_copies() -> None:
    ignored = {
        line.strip()
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    assert {".git", ".venv", "tests"} <= ignored
    for stage in dockerfile_stages():
        for args in stage.all("COPY"):
            if "--from=" in args:
                continue
            sources = [word for word in args.split() if not word.startswith("--")][:-1]
            for source in sources:
                assert source.split("/")[0] not in ignored, f".dockerignore drops {source!r}, which COPY needs"
                assert (REPO / source).exists(), f"COPY {source}: not in the repository"


@pytest.mark.slow
def test_the_wheel_the_image_installs_carries_the_page_samples_and_weights(tmp_path: Path) -> None:
    """The builder stage runs `pip install .`: whatever package-data misses, the image misses."""
    result = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(tmp_path), str(REPO)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    [wheel] = tmp_path.glob("*.whl")
    shipped = set(zipfile.ZipFile(wheel).namelist())
    static = REPO / "service" / "static"
    expected = {str(p.relative_to(REPO)) for p in static.rglob("*") if p.is_file()}
    weights = REPO / "model" / "weights" / "default"
    expected |= {str(p.relative_to(REPO)) for p in weights.glob("*") if p.is_file()}
    assert expected - shipped == set(), "files the image needs but the wheel lacks"
    assert "service/cli/__init__.py" in shipped and "model/frame.py" in shipped


# --- compose ---------------------------------------------------------------------------------------
def test_compose_has_the_demo_stack(compose_config: dict) -> None:
    services = compose_config["services"]
    assert set(services) == {"service", "prometheus", "grafana", "jaeger", "fleet-client"}
    service = services["service"]
    published = {(int(p["published"]), int(p["target"])) for p in service["ports"]}
    assert published == {(DEFAULTS["http_port"],) * 2, (DEFAULTS["grpc_port"],) * 2}
    assert service["build"]["args"]["VARIANT"] == "cpu"
    assert Path(service["build"]["context"]).resolve() == REPO


def test_fleet_client_streams_the_samples_over_grpc_once_ready(compose_config: dict) -> None:
    fleet = compose_config["services"]["fleet-client"]
    assert fleet["image"] == compose_config["services"]["service"]["image"]
    assert fleet["command"] == ["batch", "/samples", "--grpc", f"service:{DEFAULTS['grpc_port']}", "--out", "/out"]
    assert fleet["depends_on"]["service"]["condition"] == "service_healthy"
    # The outputs outlive the container: /out is a named volume, and the image makes /out the user's.
    mounts = [v.split(":")[:2] if isinstance(v, str) else [v["source"], v["target"]] for v in fleet["volumes"]]
    assert mounts == [["fleet-out", "/out"]]  # docker-compose v1 prints the short form, v2 the long one
    assert "fleet-out" in compose_config["volumes"]
    assert any("install -d -o fishdreamer -g fishdreamer /out" in run for run in dockerfile_stages()[-1].all("RUN"))
    # /samples in the image holds the page's bundled frames (the Dockerfile copies them there).
    assert any(
        args.split()[-2:] == ["service/static/samples", "/samples"] for args in dockerfile_stages()[-1].all("COPY")
    )


def test_prometheus_scrapes_the_service_metrics(compose_config: dict) -> None:
    prometheus = compose_config["services"]["prometheus"]
    mounts = {volume.split(":")[1]: Path(volume.split(":")[0]) for volume in prometheus["volumes"]}
    config_path = mounts["/etc/prometheus/prometheus.yml"]
    assert config_path.resolve() == (DOCKER_DIR / "prometheus" / "prometheus.yml").resolve()
    config = yaml.safe_load(config_path.read_text())
    [job] = config["scrape_configs"]
    assert job.get("metrics_path", "/metrics") == "/metrics"
    assert job["static_configs"][0]["targets"] == [f"service:{DEFAULTS['http_port']}"]


def test_grafana_is_provisioned_with_the_dashboard_and_anonymous_viewers(compose_config: dict) -> None:
    grafana = compose_config["services"]["grafana"]
    env = grafana["environment"]
    assert env["GF_AUTH_ANONYMOUS_ENABLED"] == "true"
    assert env["GF_AUTH_ANONYMOUS_ORG_ROLE"] == "Viewer"
    mounts = {volume.split(":")[1]: Path(volume.split(":")[0]) for volume in grafana["volumes"]}
    provisioning = mounts["/etc/grafana/provisioning"]
    [datasource] = yaml.safe_load((provisioning / "datasources" / "prometheus.yml").read_text())["datasources"]
    assert datasource["url"] == "http://prometheus:9090"
    [provider] = yaml.safe_load((provisioning / "dashboards" / "fishdreamer.yml").read_text())["providers"]
    dashboards_mount = provider["options"]["path"]
    assert (mounts[dashboards_mount] / DASHBOARD.name).resolve() == DASHBOARD.resolve()
    dashboard = json.loads(DASHBOARD.read_text())
    for panel in dashboard["panels"]:
        assert panel["datasource"]["uid"] == datasource["uid"], panel["title"]


def test_dashboard_covers_requests_latency_batching_queue_and_inference() -> None:
    expressions = " ".join(target["expr"] for target in _dashboard_targets())
    for metric in (
        "fishdreamer_requests_total",
        "fishdreamer_request_latency_seconds_bucket",
        "fishdreamer_batch_size_bucket",
        "fishdreamer_queue_depth",
        "fishdreamer_inference_seconds_bucket",
    ):
        assert metric in expressions, f"no dashboard panel queries {metric}"


def test_dashboard_covers_camera_health_and_the_process() -> None:
    expressions = " ".join(target["expr"] for target in _dashboard_targets())
    for metric in (
        "fishdreamer_cameras_drifted",
        "fishdreamer_cameras_falling_back",
        "fishdreamer_camera_frames_total",
        "fishdreamer_camera_drift_pixels_bucket",
        "fishdreamer_camera_confidence_beyond_fov_bucket",
        "process_resident_memory_bytes",
        "process_cpu_seconds_total",
        "process_open_fds",
        "python_gc_collections_total",
    ):
        assert metric in expressions, f"no dashboard panel queries {metric}"
    assert "camera_id" not in expressions  # no per-camera series exist to query (cardinality)


def test_the_service_exports_its_traces_to_jaeger_which_grafana_reads(compose_config: dict) -> None:
    from service.core.tracing import tracing_wanted

    services = compose_config["services"]
    env = services["service"]["environment"]
    assert tracing_wanted(env) == "otlp"  # the demo turns tracing on by the standard variables alone
    endpoint = urllib.parse.urlsplit(env["OTEL_EXPORTER_OTLP_ENDPOINT"])
    assert (endpoint.hostname, endpoint.port) == ("jaeger", 4318)  # Jaeger v2's OTLP/HTTP receiver
    assert services["jaeger"]["image"].startswith("jaegertracing/jaeger:2.")  # v2: OTLP in, no agent
    assert "jaeger" in services["grafana"]["depends_on"]
    grafana_mounts = {volume.split(":")[1]: Path(volume.split(":")[0]) for volume in services["grafana"]["volumes"]}
    datasources = grafana_mounts["/etc/grafana/provisioning"] / "datasources" / "jaeger.yml"
    [jaeger] = yaml.safe_load(datasources.read_text())["datasources"]
    assert (jaeger["type"], jaeger["url"]) == ("jaeger", "http://jaeger:16686")
    links = json.loads(DASHBOARD.read_text())["links"]
    explore = next(link for link in links if link["url"].startswith("/explore"))
    panes = json.loads(urllib.parse.parse_qs(urllib.parse.urlsplit(explore["url"]).query)["panes"][0])
    [query] = panes["traces"]["queries"]
    assert query["datasource"]["uid"] == jaeger["uid"] and query["service"] == env["OTEL_SERVICE_NAME"]


def _compose_fleet_command() -> list[str]:
    compose = yaml.safe_load(COMPOSE_FILE.read_text())
    return list(compose["services"]["fleet-client"]["command"])


def test_compose_commands_parse_with_the_cli() -> None:
    """The fleet client's command line and the image's entry command are both valid `fishdreamer` calls."""
    from service.cli import build_parser

    parser = build_parser()
    for argv in (_compose_fleet_command(), entry_command()[1:]):
        args = parser.parse_args(argv)
        assert callable(getattr(args, "handler", None)), argv


def _dashboard_targets() -> list[dict]:
    return [target for panel in json.loads(DASHBOARD.read_text())["panels"] for target in panel["targets"]]


def _dashboard_metric_names() -> set[str]:
    names = set()
    for target in _dashboard_targets():
        names.update(re.findall(r"\b(?:fishdreamer|process|python)_[a-z_]+", target["expr"]))
    return names


# --- the entry command, for real -------------------------------------------------------------------
@pytest.mark.slow
def test_entry_command_serves_and_the_healthcheck_follows_readiness(tmp_path: Path) -> None:
    healthcheck = healthcheck_command()
    probe = [sys.executable, *healthcheck[1:]]  # the image's python3 is the venv's interpreter

    def run_probe(port: int) -> int:
        env = {**os.environ, "FISHDREAMER_HTTP_PORT": str(port)}
        return subprocess.run(probe, env=env, capture_output=True, timeout=30, check=False).returncode

    assert run_probe(free_port()) != 0, "the health check must fail when nothing listens"
    with serve_entry_command(tmp_path) as server:
        assert run_probe(server.http_port) == 0, server.log_tail()
        with urllib.request.urlopen(server.base_url + "/v1/model", timeout=10) as response:
            batching = json.loads(response.read())["batching"]
        assert batching["max_batch_size"] == 2, batching  # auto on a CPU: the best CPU batch
        with urllib.request.urlopen(server.base_url + "/metrics", timeout=10) as response:
            exposition = response.read().decode()
        families = {family.name for family in text_string_to_metric_families(exposition)}
        exposed = families | {name + "_total" for name in families}
        for suffix in ("_bucket", "_sum", "_count"):
            exposed |= {name + suffix for name in families}
        missing = _dashboard_metric_names() - exposed
        assert not missing, f"the dashboard queries metrics the service does not export: {sorted(missing)}"

        # The compose fleet client's own command, aimed at this server instead of `service:50051`.
        samples = tmp_path / "samples"
        shutil.copytree(REPO / "service" / "static" / "samples", samples, ignore=shutil.ignore_patterns("truth"))
        fleet_command = _compose_fleet_command()
        fleet_command[fleet_command.index("/samples")] = str(samples)
        fleet_command[fleet_command.index("--grpc") + 1] = f"127.0.0.1:{server.grpc_port}"
        fleet_command[fleet_command.index("--out") + 1] = str(samples / "completed")
        fleet = subprocess.run(
            [venv_executable(SERVE_COMMAND[0]), *fleet_command],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        frames = sorted(p.name for p in samples.iterdir() if p.is_file())
        assert fleet.returncode == 0, fleet.stdout + fleet.stderr
        assert f"{len(frames)}/{len(frames)} frames completed" in fleet.stdout, fleet.stdout
        assert (samples / "completed" / "metrics.csv").is_file()
        process = server.process
    assert process.returncode == 0, "SIGTERM must stop the server cleanly (exit 0)"
