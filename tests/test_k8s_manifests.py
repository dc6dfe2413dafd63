"""deploy/k8s renders, validates, and agrees with the service it deploys.

Every directory users apply is rendered with ``kubectl kustomize`` and every object validated
(tests/k8s_support.py). The consistency checks run against a real ``fishdreamer serve`` started
with the ConfigMap's own settings: probe paths and ports answer, the HPA's metric is one /metrics
exports, the grace period outlasts the service's longest shutdown, the pod user is the image's.
"""

from __future__ import annotations

import re
import shutil
import subprocess

import grpc
import httpx
import pytest
import yaml
from grpc_health.v1 import health_pb2, health_pb2_grpc
from prometheus_client.parser import text_string_to_metric_families

from service.cli.serve_commands import longest_shutdown_s
from service.core.settings import ENV_PREFIX, ServiceSettings
from tests import k8s_checks as checks
from tests.k8s_support import (
    INSTALL_HINT,
    K8S,
    KSERVE_PREDICTOR_FIELDS,
    NAMESPACES,
    RENDERED,
    REQUIRED_CRDS,
    kubectl,
    problems,
    render,
)
from tests.service_support import REPO, start_server

pytestmark = pytest.mark.skipif(kubectl() is None, reason=f"kubectl (with kustomize) not found; {INSTALL_HINT}")

# bench/bench_soak.py --runtime auto --mix 640x480:1 (docs/deployment.md "Scaling out"): the default runtime's warm
# idle RSS and the per-request footprint at 640x480.
SOAK_IDLE_MIB = 783.1
SOAK_FOOTPRINT_MIB = 16.5
SETTINGS_OUTSIDE_SERVICE_SETTINGS = {"FISHDREAMER_CACHE"}  # read by model/predictor.py (ONNX export cache)
READ_BY_KSERVE = {"PROTOCOL"}  # the predictor's protocol, read by KServe's controller, not by the service


@pytest.fixture(scope="module")
def rendered() -> dict[str, list[dict]]:
    return {directory: render(K8S / directory) for directory in RENDERED}


def find(objects: list[dict], kind: str, name: str | None = None) -> dict:
    matches = [o for o in objects if o["kind"] == kind and (name is None or o["metadata"]["name"] == name)]
    assert len(matches) == 1, f"expected one {kind} {name or ''}, found {len(matches)}"
    return matches[0]


def containers(objects: list[dict]) -> list[tuple[str, dict, dict]]:
    """(object name, pod spec, container) for every workload container: Deployments and KServe predictors."""
    found = []
    for obj in objects:
        if obj["kind"] == "Deployment":
            pod = obj["spec"]["template"]["spec"]
        elif obj["kind"] == "InferenceService":
            pod = obj["spec"]["predictor"]
        else:
            continue
        found += [(f"{obj['kind']} {obj['metadata']['name']}", pod, c) for c in pod["containers"]]
    return found


def container_env(objects: list[dict], container: dict) -> dict[str, str]:
    env: dict[str, str] = {}
    for source in container.get("envFrom", []):
        env.update(find(objects, "ConfigMap", source["configMapRef"]["name"])["data"])
    env.update({e["name"]: e["value"] for e in container.get("env", []) if "value" in e})
    return {k: v for k, v in env.items() if k not in READ_BY_KSERVE}


def settings_of(env: dict[str, str]) -> ServiceSettings:
    fields = {k[len(ENV_PREFIX) :].lower(): v for k, v in env.items() if k not in SETTINGS_OUTSIDE_SERVICE_SETTINGS}
    return ServiceSettings(**fields)


def mib(quantity: str) -> float:
    number, unit = re.fullmatch(r"(\d+(?:\.\d+)?)(Mi|Gi)", quantity).groups()
    return float(number) * (1024 if unit == "Gi" else 1)


# --- render and validate --------------------------------------------------------------------------
@pytest.mark.parametrize("directory", RENDERED)
def test_every_object_validates(rendered, directory):
    objects = rendered[directory]
    assert objects, f"{directory} rendered nothing"
    found = [problem for obj in objects for problem in problems(obj)]
    assert not found, f"{directory}:\n" + "\n".join(found)


# --- applies as it is: namespaces, references, ownership, protocol, CRDs ------------------------------
@pytest.mark.parametrize("directory", RENDERED)
def test_every_object_lands_in_its_namespace_with_the_common_labels(rendered, directory):
    namespace, shipped = NAMESPACES[directory]
    found = checks.namespace_problems(rendered[directory], namespace, shipped)
    assert not found, f"{directory}:\n" + "\n".join(found)


@pytest.mark.parametrize("directory", RENDERED)
def test_every_reference_resolves_within_the_render(rendered, directory):
    found = checks.reference_problems(rendered[directory])
    assert not found, f"{directory}:\n" + "\n".join(found)


@pytest.mark.parametrize("directory", RENDERED)
def test_no_field_an_autoscaler_owns_is_set(rendered, directory):
    found = checks.autoscaler_owned_problems(rendered[directory])
    assert not found, f"{directory}:\n" + "\n".join(found)


@pytest.mark.parametrize("directory", RENDERED)
def test_kserve_reads_protocol_v2(rendered, directory):
    found = checks.kserve_problems(rendered[directory])
    assert not found, f"{directory}:\n" + "\n".join(found)


def test_kserve_protocol_is_read_as_kserve_reads_it():
    service = yaml.safe_load((K8S / "kserve" / "inferenceservice.yaml").read_text())
    assert checks.kserve_protocol(service) == "v2"
    container = service["spec"]["predictor"]["containers"][0]
    container["env"] = [e for e in container["env"] if e["name"] != "PROTOCOL"]
    assert checks.kserve_protocol(service) == "v1"  # KServe's default
    assert "KServe reads protocol 'v1'" in checks.kserve_problems([service])[0]
    container["env"].append({"name": "PROTOCOL", "value": "grpc-v2"})  # the validating webhook refuses it
    assert len(checks.kserve_problems([service])) == 2


@pytest.mark.parametrize("directory", RENDERED)
def test_knative_accepts_every_serverless_predictor(rendered, directory):
    found = checks.knative_problems(rendered[directory], KSERVE_PREDICTOR_FIELDS)
    assert not found, f"{directory}:\n" + "\n".join(found)


def test_the_raw_predictors_with_the_annotation_dropped_are_what_knative_refuses(rendered):
    services = [o for o in rendered["kserve"] if o["kind"] == "InferenceService"]
    assert services and not any(checks.serverless(s) for s in services)
    for service in services:  # what the README used to suggest: drop the annotation for Knative
        del service["metadata"]["annotations"]["serving.kserve.io/deploymentMode"]
    found = checks.knative_problems(services, KSERVE_PREDICTOR_FIELDS)
    for field in ("spec.predictor.securityContext", "spec.predictor.terminationGracePeriodSeconds", "lifecycle"):
        assert any(field in p for p in found), (field, found)
    serverless = [o for o in rendered["kserve-serverless"] if o["kind"] == "InferenceService"]
    assert len(serverless) == 2 and all(checks.serverless(s) for s in serverless)


@pytest.mark.parametrize("directory", RENDERED)
def test_each_directory_needs_only_the_crds_it_names(rendered, directory):
    assert checks.needed_crds(rendered[directory]) == REQUIRED_CRDS[directory]


def test_the_bare_overlay_needs_no_crd_and_still_autoscales(rendered):
    objects = rendered["overlays/bare"]
    assert checks.needed_crds(objects) == set()
    hpa = find(objects, "HorizontalPodAutoscaler")
    assert [m["type"] for m in hpa["spec"]["metrics"]] == ["Resource"]  # metrics-server's CPU, no adapter
    assert "ServiceMonitor" not in {o["kind"] for o in objects}


def test_no_pod_clamps_its_stream_window(rendered):
    for directory in ("overlays/cpu", "overlays/gpu", "overlays/keda", "overlays/bare", "kserve", "kserve-serverless"):
        for where, _, container in containers(rendered[directory]):
            settings = settings_of(container_env(rendered[directory], container))
            assert settings.stream_max_in_flight <= settings.max_queue, f"{directory} {where}: warns at start"


def test_the_service_monitor_carries_the_release_label(rendered):
    for directory in ("overlays/cpu", "overlays/gpu", "overlays/keda"):
        labels = find(rendered[directory], "ServiceMonitor")["metadata"]["labels"]
        assert labels.get("release"), f"{directory}: kube-prometheus-stack selects ServiceMonitors by release"


def test_queue_queries_take_one_value_per_pod(rendered):
    adapter = yaml.safe_load(find(rendered["prometheus-adapter"], "ConfigMap")["data"]["config.yaml"])
    for rule in adapter["rules"]:
        assert re.match(r"^\w+ by \(<<\.GroupBy>>\) \(", rule["metricsQuery"]), rule["metricsQuery"]
    for trigger in find(rendered["overlays/keda"], "ScaledObject")["spec"]["triggers"]:
        if trigger["type"] == "prometheus":
            assert re.match(r"^sum\(\w+ by \(pod\) \(", trigger["metadata"]["query"]), trigger["metadata"]["query"]


def test_the_keda_query_reads_the_scaled_objects_own_namespace(rendered):
    scaled = find(rendered["overlays/keda"], "ScaledObject")
    for trigger in scaled["spec"]["triggers"]:
        if trigger["type"] == "prometheus":
            namespaces = set(re.findall(r'namespace="([^"]+)"', trigger["metadata"]["query"]))
            assert namespaces == {scaled["metadata"]["namespace"]}, trigger["metadata"]["query"]


def _overlay_copy(tmp_path, kustomization: dict) -> list[dict]:
    """A copy of deploy/k8s with one more overlay, rendered (the checks below must catch what it breaks)."""
    tree = tmp_path / "k8s"
    shutil.copytree(K8S, tree)
    overlay = tree / "overlays" / "broken"
    overlay.mkdir()
    overlay.joinpath("kustomization.yaml").write_text(
        yaml.safe_dump({"apiVersion": "kustomize.config.k8s.io/v1beta1", "kind": "Kustomization", **kustomization})
    )
    return render(overlay)


def test_the_checks_catch_an_overlay_that_leaves_namespace_and_labels_to_base(tmp_path):
    components = ["queue-hpa", "servicemonitor", "cpu"]  # overlays/cpu as it was: namespace only in base
    objects = _overlay_copy(
        tmp_path, {"resources": ["../../base"], "components": [f"../../components/{c}" for c in components]}
    )
    found = checks.namespace_problems(objects, "fishdreamer", shipped=True)
    assert any(p.startswith("HorizontalPodAutoscaler fishdreamer: in namespace None") for p in found), found
    assert any(p.startswith("ServiceMonitor fishdreamer: without the common labels") for p in found), found
    refs = checks.reference_problems(objects)
    assert any("scaleTargetRef Deployment fishdreamer is not in namespace None" in p for p in refs), refs
    assert any(p.startswith("ServiceMonitor fishdreamer: selector") for p in refs), refs


def test_the_checks_catch_replicas_a_secret_and_a_selector_that_resolve_nowhere(tmp_path):
    patch = (
        "- {op: add, path: /spec/replicas, value: 2}\n"
        "- {op: replace, path: /spec/template/spec/containers/0/env/0/valueFrom/secretKeyRef/name, value: other}\n"
    )
    objects = _overlay_copy(
        tmp_path,
        {
            "namespace": "fishdreamer",
            "resources": ["../../base"],
            "components": ["../../components/queue-hpa", "../../components/cpu"],
            "patches": [
                {"target": {"kind": "Deployment", "name": "fishdreamer"}, "patch": patch},
                {
                    "target": {"kind": "Service", "name": "fishdreamer-http"},
                    "patch": "- {op: add, path: /spec/selector/app.kubernetes.io~1component, value: nothing}\n",
                },
            ],
        },
    )
    assert checks.autoscaler_owned_problems(objects) == [
        "Deployment fishdreamer: spec.replicas 2 is owned by HorizontalPodAutoscaler fishdreamer; "
        "each `kubectl apply` would reset the scaled count"
    ]
    refs = checks.reference_problems(objects)
    assert any("env FISHDREAMER_API_KEY names Secret other" in p for p in refs), refs
    assert any(p.startswith("Service fishdreamer-http: selector") for p in refs), refs


def test_the_checks_catch_a_kserve_directory_without_its_namespace(rendered):
    objects = [o for o in rendered["kserve"] if o["kind"] != "Namespace"]
    found = checks.namespace_problems(objects, "fishdreamer", shipped=True)
    assert found == ["Namespace fishdreamer: the render creates [], so a fresh cluster has no 'fishdreamer'"]


def test_a_crd_kind_is_named_as_needed(rendered):
    assert checks.needed_crds(rendered["overlays/cpu"] + rendered["kserve"]) == {
        "monitoring.coreos.com/ServiceMonitor",
        "serving.kserve.io/InferenceService",
    }


def test_the_overlays_hold_what_they_promise(rendered):
    for directory in ("overlays/cpu", "overlays/gpu"):
        kinds = {o["kind"] for o in rendered[directory]}
        assert {
            "Deployment",
            "Service",
            "PodDisruptionBudget",
            "ConfigMap",
            "Secret",
            "HorizontalPodAutoscaler",
            "ServiceMonitor",
        } <= kinds, directory
        assert "ScaledObject" not in kinds
    keda = {o["kind"] for o in rendered["overlays/keda"]}
    assert "ScaledObject" in keda and "HorizontalPodAutoscaler" not in keda  # KEDA makes its own HPA
    images = {
        d: find(rendered[d], "Deployment")["spec"]["template"]["spec"]["containers"][0]["image"]
        for d in ("overlays/cpu", "overlays/gpu")
    }
    assert images == {"overlays/cpu": "fishdreamer-serving:cpu", "overlays/gpu": "fishdreamer-serving:cuda"}
    gpu = find(rendered["overlays/gpu"], "Deployment")["spec"]["template"]["spec"]["containers"][0]
    assert gpu["resources"]["limits"]["nvidia.com/gpu"] == 1
    assert find(rendered["overlays/gpu"], "ConfigMap")["data"]["FISHDREAMER_DEVICE"] == "cuda"


def _broken_copy(tmp_path, patch: str, target_kind: str, components: list[str]) -> list[dict]:
    tree = tmp_path / "k8s"
    shutil.copytree(K8S, tree)
    overlay = tree / "overlays" / "broken"
    overlay.mkdir()
    overlay.joinpath("kustomization.yaml").write_text(
        yaml.safe_dump(
            {
                "apiVersion": "kustomize.config.k8s.io/v1beta1",
                "kind": "Kustomization",
                "resources": ["../../base"],
                "components": [f"../../components/{c}" for c in components],
                "patches": [{"target": {"kind": target_kind, "name": "fishdreamer"}, "patch": patch}],
            }
        )
    )
    return render(overlay)


def test_a_broken_built_in_field_is_named_with_its_object(tmp_path):
    objects = _broken_copy(
        tmp_path,
        "- op: replace\n  path: /spec/template/spec/containers/0/ports/0/containerPort\n  value: eight-thousand\n",
        "Deployment",
        ["cpu"],
    )
    found = problems(find(objects, "Deployment"))
    assert len(found) == 1, found
    assert found[0].startswith("Deployment fishdreamer: spec.template.spec.containers[0].ports[0].containerPort: ")


def test_an_unknown_built_in_field_is_an_error(tmp_path):
    objects = _broken_copy(tmp_path, "- op: add\n  path: /spec/replica\n  value: 3\n", "Deployment", ["cpu"])
    found = problems(find(objects, "Deployment"))
    assert found and found[0].startswith("Deployment fishdreamer: ") and "replica" in found[0], found


def test_a_broken_crd_field_is_named_with_its_object(tmp_path):
    objects = _broken_copy(
        tmp_path,
        "- op: replace\n  path: /spec/triggers/0/metadata/threshold\n  value: 4\n",
        "ScaledObject",
        ["cpu", "keda"],
    )
    found = problems(find(objects, "ScaledObject"))
    assert found == ["ScaledObject fishdreamer: spec.triggers[0].metadata.threshold: 4 is not of type 'string'"]


def test_a_kserve_predictor_is_checked_as_a_pod_spec():
    service = yaml.safe_load((K8S / "kserve" / "inferenceservice.yaml").read_text())
    service["spec"]["predictor"]["containers"][0]["resources"]["limits"]["memory"] = ["2816Mi"]
    found = problems(service)
    assert found and found[0].startswith("InferenceService fishdreamer: spec.predictor.containers[0].resources"), found


# --- consistency with the image and the service ---------------------------------------------------
def test_the_pod_runs_as_the_image_user_on_the_image_ports(rendered):
    dockerfile = (REPO / "Dockerfile").read_text()
    uid, gid = map(int, re.search(r"^USER (\d+):(\d+)$", dockerfile, re.MULTILINE).groups())
    exposed = {int(p) for p in re.search(r"^EXPOSE (.+)$", dockerfile, re.MULTILINE).group(1).split()}
    assert re.search(r'^ENTRYPOINT \["fishdreamer"\]$', dockerfile, re.MULTILINE)
    for directory in ("overlays/cpu", "overlays/gpu", "overlays/keda", "overlays/bare", "kserve", "kserve-serverless"):
        for where, pod, container in containers(rendered[directory]):
            security = {**pod.get("securityContext", {}), **container.get("securityContext", {})}
            assert (security["runAsUser"], security["runAsGroup"]) == (uid, gid), f"{directory} {where}"
            assert security["runAsNonRoot"] and security["readOnlyRootFilesystem"], f"{directory} {where}"
            assert container["args"][0] == "serve", f"{directory} {where}: the image's entry point runs `fishdreamer`"
            ports = {p["containerPort"] for p in container["ports"]}
            assert ports <= exposed, f"{directory} {where}: {ports} not all EXPOSEd ({exposed})"
            env = container_env(rendered[directory], container)
            mounts = {m["mountPath"] for m in container.get("volumeMounts", [])}
            assert env["FISHDREAMER_CACHE"] in mounts, f"{directory} {where}: the cache dir must be a writable mount"


def test_every_configured_variable_is_a_setting_the_service_knows(rendered):
    known = {ENV_PREFIX + name.upper() for name in ServiceSettings.model_fields} | SETTINGS_OUTSIDE_SERVICE_SETTINGS
    for directory in ("overlays/cpu", "overlays/gpu", "overlays/keda", "overlays/bare", "kserve", "kserve-serverless"):
        for where, _, container in containers(rendered[directory]):
            env = container_env(rendered[directory], container)
            assert set(env) <= known, f"{directory} {where}: unknown variables {set(env) - known}"
            settings_of(env)  # and the service accepts their values


def test_the_grace_period_outlasts_the_longest_shutdown(rendered):
    for directory in ("overlays/cpu", "overlays/gpu", "overlays/keda", "overlays/bare", "kserve"):
        for where, pod, container in containers(rendered[directory]):
            settings = settings_of(container_env(rendered[directory], container))
            command = container["lifecycle"]["preStop"]["exec"]["command"]
            assert command[0] == "sleep", command
            budget = float(command[1]) + longest_shutdown_s(settings)
            assert pod["terminationGracePeriodSeconds"] > budget, (
                f"{directory} {where}: terminationGracePeriodSeconds {pod['terminationGracePeriodSeconds']} must "
                f"exceed preStop {command[1]} s + drain {settings.drain_timeout_s} s + model grace = {budget} s"
            )


KNATIVE_REVISION_TIMEOUT_S = 300  # Knative's default revision timeout, which it makes the pods' grace period


def test_knatives_grace_period_outlasts_the_longest_shutdown(rendered):
    for where, pod, container in containers(rendered["kserve-serverless"]):
        assert "terminationGracePeriodSeconds" not in pod and "lifecycle" not in container, where
        settings = settings_of(container_env(rendered["kserve-serverless"], container))
        assert longest_shutdown_s(settings) < KNATIVE_REVISION_TIMEOUT_S, where


def test_cpu_memory_covers_the_soak_bound_for_the_configured_queue(rendered):
    objects = rendered["overlays/cpu"]
    container = find(objects, "Deployment")["spec"]["template"]["spec"]["containers"][0]
    settings = settings_of(container_env(objects, container))
    bound = SOAK_IDLE_MIB + settings.max_queue * SOAK_FOOTPRINT_MIB
    assert mib(container["resources"]["requests"]["memory"]) >= bound
    assert mib(container["resources"]["limits"]["memory"]) > bound


def test_services_and_the_service_monitor_reach_named_container_ports(rendered):
    for directory in ("overlays/cpu", "overlays/gpu", "overlays/keda"):
        objects = rendered[directory]
        deployment = find(objects, "Deployment")
        template = deployment["spec"]["template"]
        ports = {p["name"]: p["containerPort"] for p in template["spec"]["containers"][0]["ports"]}
        services = [o for o in objects if o["kind"] == "Service"]
        for service in services:
            selector = service["spec"]["selector"]
            assert selector.items() <= template["metadata"]["labels"].items(), service["metadata"]["name"]
            for port in service["spec"]["ports"]:
                assert port["targetPort"] in ports, f"{service['metadata']['name']}: {port['targetPort']}"
        grpc_services = [s for s in services if s["spec"]["ports"][0]["name"] == "grpc"]
        assert grpc_services and all(s["spec"]["ports"][0]["appProtocol"] == "grpc" for s in grpc_services)
        monitor = find(objects, "ServiceMonitor")
        scraped = [
            s for s in services if monitor["spec"]["selector"]["matchLabels"].items() <= s["metadata"]["labels"].items()
        ]
        assert [s["metadata"]["name"] for s in scraped] == ["fishdreamer-http"], directory
        endpoint = monitor["spec"]["endpoints"][0]
        assert endpoint["port"] in {p["name"] for p in scraped[0]["spec"]["ports"]}
        assert endpoint["authorization"]["credentials"]["name"] == find(objects, "Secret")["metadata"]["name"]
        pdb = find(objects, "PodDisruptionBudget")
        assert pdb["spec"]["selector"]["matchLabels"].items() <= template["metadata"]["labels"].items()


# --- against a real server started from the ConfigMap -------------------------------------------
@pytest.fixture(scope="module")
def configured_server(rendered, compact_weights, tmp_path_factory):
    """``fishdreamer serve`` with overlays/cpu's settings (loopback, free ports, test weights)."""
    env = find(rendered["overlays/cpu"], "ConfigMap")["data"]
    skipped = {"FISHDREAMER_HTTP_HOST", "FISHDREAMER_GRPC_HOST", "FISHDREAMER_HTTP_PORT", "FISHDREAMER_GRPC_PORT"}
    settings = {k[len(ENV_PREFIX) :].lower(): v for k, v in env.items() if k not in skipped}
    settings["cache"] = str(tmp_path_factory.mktemp("cache"))
    server = start_server(compact_weights, **settings)
    yield server
    assert server.terminate() == 0, server.log()


def _probes(container: dict) -> list[tuple[str, dict]]:
    kinds = ("startupProbe", "livenessProbe", "readinessProbe")
    return [(kind, container[kind]) for kind in kinds if kind in container]


def test_every_probe_answers_on_a_real_server(rendered, configured_server):
    checked = 0
    for directory in ("overlays/cpu", "kserve"):
        for where, _, container in containers(rendered[directory]):
            named = {p["name"]: p["containerPort"] for p in container["ports"]}
            env = container_env(rendered[directory], container)
            for kind, probe in _probes(container):
                label = f"{directory} {where} {kind}"
                if "httpGet" in probe:
                    port = probe["httpGet"]["port"]
                    assert named.get(port, port) == int(env["FISHDREAMER_HTTP_PORT"]), label
                    response = httpx.get(configured_server.url + probe["httpGet"]["path"], timeout=5)
                    assert response.status_code == 200, f"{label}: {probe['httpGet']['path']} {response.status_code}"
                elif "grpc" in probe:
                    assert probe["grpc"]["port"] == int(env["FISHDREAMER_GRPC_PORT"]), label
                    with grpc.insecure_channel(configured_server.grpc_address) as channel:
                        reply = health_pb2_grpc.HealthStub(channel).Check(
                            health_pb2.HealthCheckRequest(service=probe["grpc"].get("service", "")), timeout=5
                        )
                    assert reply.status == health_pb2.HealthCheckResponse.SERVING, label
                else:
                    assert probe["tcpSocket"]["port"] in set(named.values()), label
                checked += 1
    assert checked >= 9


def test_the_readiness_probe_is_the_one_that_leaves_rotation(rendered):
    container = find(rendered["overlays/cpu"], "Deployment")["spec"]["template"]["spec"]["containers"][0]
    assert container["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert container["livenessProbe"]["httpGet"]["path"] == "/healthz"  # a stalled batch must not kill the pod


def _exported(server) -> set[str]:
    text = httpx.get(server.url + "/metrics", timeout=5).text
    return {sample.name for family in text_string_to_metric_families(text) for sample in family.samples}


# --- the optional camera-alerts component ----------------------------------------------------------
CAMERA_ALERTS_OVERLAY = {  # overlays/cpu with the optional component added, as docs/operations.md says to
    "namespace": "fishdreamer",
    "resources": ["../../base"],
    "components": [f"../../components/{c}" for c in ("queue-hpa", "servicemonitor", "cpu", "camera-alerts")],
}


@pytest.fixture(scope="module")
def camera_alerts(tmp_path_factory) -> list[dict]:
    return _overlay_copy(tmp_path_factory.mktemp("camera-alerts"), CAMERA_ALERTS_OVERLAY)


def test_the_camera_alerts_component_validates_and_needs_only_the_operator(camera_alerts):
    rule = find(camera_alerts, "PrometheusRule")
    assert problems(rule) == []
    assert rule["metadata"]["namespace"] == "fishdreamer"
    assert rule["metadata"]["labels"]["release"] == "kube-prometheus-stack"  # the operator's default rule selector
    assert checks.needed_crds(camera_alerts) == {
        "monitoring.coreos.com/ServiceMonitor",
        "monitoring.coreos.com/PrometheusRule",
    }
    alerts = {r["alert"]: r for group in rule["spec"]["groups"] for r in group["rules"]}
    assert set(alerts) == {"FishDreamerCameraDrifted", "FishDreamerCameraFallbackRising"}
    assert "camera_id" not in " ".join(r["expr"] for r in alerts.values())  # aggregates only: no camera label
    assert problems({**rule, "spec": {"groups": [{"name": "g", "rules": [{"alert": "A"}]}]}})  # the check bites


def test_the_camera_alerts_read_metrics_the_server_exports(camera_alerts, configured_server):
    exported = _exported(configured_server)
    rule = find(camera_alerts, "PrometheusRule")
    for group in rule["spec"]["groups"]:
        for alert in group["rules"]:
            names = set(re.findall(r"\b(fishdreamer_[a-z_]+)\b", alert["expr"]))
            assert names and names <= exported, f"{alert['alert']} reads {names - exported}, not exported"


@pytest.mark.skipif(shutil.which("promtool") is None, reason="no promtool on PATH (Debian package prometheus)")
def test_the_camera_alerts_fire_when_they_should(camera_alerts, tmp_path):
    """Prometheus' own rule checker and unit tests (alerts.test.yaml: a drifted camera, a rising fallback rate,
    and a fleet whose fallback share was always high, which must not fire)."""
    rule = find(camera_alerts, "PrometheusRule")
    (tmp_path / "rules.yaml").write_text(yaml.safe_dump({"groups": rule["spec"]["groups"]}))
    shutil.copy(K8S / "components" / "camera-alerts" / "alerts.test.yaml", tmp_path)
    for command in (["check", "rules", "rules.yaml"], ["test", "rules", "alerts.test.yaml"]):
        done = subprocess.run(["promtool", *command], cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stdout + done.stderr


def test_the_pod_exports_its_process_metrics(configured_server):
    text = httpx.get(configured_server.url + "/metrics", timeout=5).text
    samples = {s.name: s.value for family in text_string_to_metric_families(text) for s in family.samples}
    for name in ("process_resident_memory_bytes", "process_cpu_seconds_total", "process_open_fds"):
        assert name in samples, f"/metrics lacks {name}"
    assert samples["process_resident_memory_bytes"] > 50 * 2**20  # the server's own RSS, model loaded
    assert samples["process_open_fds"] > 0


def test_the_autoscalers_read_a_metric_the_server_exports(rendered, configured_server):
    exported = _exported(configured_server)
    adapter = yaml.safe_load(find(rendered["prometheus-adapter"], "ConfigMap")["data"]["config.yaml"])
    served = {}  # custom metric name the adapter serves -> the series it reads
    for rule in adapter["rules"]:
        series = re.match(r"[a-zA-Z_:][a-zA-Z0-9_:]*", rule["seriesQuery"]).group(0)
        served[rule.get("name", {}).get("as") or series] = series
    for directory in ("overlays/cpu", "overlays/gpu"):
        hpa = find(rendered[directory], "HorizontalPodAutoscaler")
        assert hpa["spec"]["scaleTargetRef"]["name"] == find(rendered[directory], "Deployment")["metadata"]["name"]
        kinds = [m["type"] for m in hpa["spec"]["metrics"]]
        assert kinds[0] == "Pods" and "Resource" in kinds, "queue first, CPU second"
        for metric in hpa["spec"]["metrics"]:
            if metric["type"] == "Pods":
                name = metric["pods"]["metric"]["name"]
                assert name in served, f"{directory}: no prometheus-adapter rule serves {name}"
                assert served[name] in exported, f"{directory}: /metrics does not export {served[name]}"
    scaled = find(rendered["overlays/keda"], "ScaledObject")
    for trigger in scaled["spec"]["triggers"]:
        if trigger["type"] == "prometheus":
            names = set(re.findall(r"\b(fishdreamer_[a-z_]+)\b", trigger["metadata"]["query"]))
            assert names and names <= exported, f"ScaledObject reads {names - exported}, not exported"
