"""What a rendered directory must hold to apply as it is: each check returns problems ('Kind name: what'), [] when fine.

These read a render (``tests.k8s_support.render``) the way the cluster will: namespaces and labels as
written, references resolved by name within the render, fields an autoscaler owns, the protocol KServe
derives, and which kinds need a CRD. They are functions so a test can run them on a broken copy too.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import kubernetes_validate

from tests.k8s_support import KUBERNETES_VERSION, object_name

COMMON_LABELS = {"app.kubernetes.io/name": "fishdreamer", "app.kubernetes.io/part-of": "fishdreamer-serving"}
# Kinds without a namespace among those a kustomization of ours could render.
CLUSTER_SCOPED = {
    "Namespace",
    "CustomResourceDefinition",
    "ClusterRole",
    "ClusterRoleBinding",
    "PriorityClass",
    "StorageClass",
    "PersistentVolume",
    "APIService",
    "ValidatingWebhookConfiguration",
    "MutatingWebhookConfiguration",
}
WORKLOADS = {"Deployment", "StatefulSet", "DaemonSet", "ReplicaSet"}
AUTOSCALERS = {"HorizontalPodAutoscaler", "ScaledObject"}


def _meta(obj: dict[str, Any]) -> dict[str, Any]:
    return obj.get("metadata", {})


def _namespace(obj: dict[str, Any]) -> str | None:
    return _meta(obj).get("namespace")


def _by(objects: list[dict[str, Any]], kind: str, namespace: str | None, name: str) -> dict[str, Any] | None:
    for obj in objects:
        if obj.get("kind") == kind and _meta(obj).get("name") == name and _namespace(obj) == namespace:
            return obj
    return None


# --- namespace and labels -------------------------------------------------------------------------
def namespace_problems(objects: list[dict[str, Any]], namespace: str, shipped: bool) -> list[str]:
    """Every namespaced object in ``namespace`` with the common labels; the Namespace itself in the render
    when ``shipped`` (a directory applied to a fresh cluster), never when the namespace is someone else's."""
    found = []
    for obj in objects:
        labels = _meta(obj).get("labels") or {}
        missing = {k: v for k, v in COMMON_LABELS.items() if labels.get(k) != v}
        if missing:
            found.append(f"{object_name(obj)}: without the common labels {missing}")
        if obj.get("kind") not in CLUSTER_SCOPED and _namespace(obj) != namespace:
            found.append(
                f"{object_name(obj)}: in namespace {_namespace(obj)!r}, not {namespace!r} "
                "(no namespace = whatever namespace kubectl's context is on)"
            )
    namespaces = [_meta(o).get("name") for o in objects if o.get("kind") == "Namespace"]
    if shipped and namespaces != [namespace]:
        found.append(f"Namespace {namespace}: the render creates {namespaces}, so a fresh cluster has no {namespace!r}")
    if not shipped and namespaces:
        found.append(f"Namespace {namespaces}: created here, but {namespace!r} belongs to another install")
    return found


# --- references -----------------------------------------------------------------------------------
def pod_specs(objects: list[dict[str, Any]]) -> Iterator[tuple[dict[str, Any], dict[str, Any], dict[str, str]]]:
    """(owner, pod spec, pod labels) of every workload: Deployments and the like, and KServe predictors."""
    for obj in objects:
        if obj.get("kind") in WORKLOADS:
            template = obj["spec"]["template"]
            yield obj, template.get("spec", {}), template.get("metadata", {}).get("labels") or {}
        elif obj.get("kind") == "InferenceService":
            yield obj, obj["spec"]["predictor"], {}


def _pod_references(pod: dict[str, Any]) -> Iterator[tuple[str, str, str]]:
    """(kind, name, where) of every ConfigMap, Secret and ServiceAccount a pod spec names."""
    if pod.get("serviceAccountName"):
        yield "ServiceAccount", pod["serviceAccountName"], "serviceAccountName"
    for container in [*pod.get("initContainers", []), *pod.get("containers", [])]:
        where = f"container {container.get('name')}"
        for source in container.get("envFrom", []):
            if "configMapRef" in source:
                yield "ConfigMap", source["configMapRef"]["name"], f"{where} envFrom"
            if "secretRef" in source:
                yield "Secret", source["secretRef"]["name"], f"{where} envFrom"
        for env in container.get("env", []):
            value_from = env.get("valueFrom", {})
            if "configMapKeyRef" in value_from:
                yield "ConfigMap", value_from["configMapKeyRef"]["name"], f"{where} env {env['name']}"
            if "secretKeyRef" in value_from:
                yield "Secret", value_from["secretKeyRef"]["name"], f"{where} env {env['name']}"
    for volume in pod.get("volumes", []):
        if "configMap" in volume:
            yield "ConfigMap", volume["configMap"]["name"], f"volume {volume['name']}"
        if "secret" in volume:
            yield "Secret", volume["secret"]["secretName"], f"volume {volume['name']}"


def _selects(selector: dict[str, str], labels: dict[str, str]) -> bool:
    return bool(selector) and selector.items() <= labels.items()


def reference_problems(objects: list[dict[str, Any]]) -> list[str]:
    """Every scaleTargetRef, Service / PDB / ServiceMonitor selector and ConfigMap / Secret / ServiceAccount
    reference resolves to an object of this render in the referrer's namespace."""
    found = []
    templates = [(_namespace(owner), labels) for owner, _, labels in pod_specs(objects) if labels]
    for owner, pod, _ in pod_specs(objects):
        for kind, name, where in _pod_references(pod):
            if _by(objects, kind, _namespace(owner), name) is None:
                found.append(f"{object_name(owner)}: {where} names {kind} {name}, not in namespace {_namespace(owner)}")
    for obj in objects:
        kind, namespace, spec = obj.get("kind"), _namespace(obj), obj.get("spec", {})
        if kind in AUTOSCALERS:
            ref = spec["scaleTargetRef"]
            if _by(objects, ref.get("kind", "Deployment"), namespace, ref["name"]) is None:
                found.append(
                    f"{object_name(obj)}: scaleTargetRef {ref.get('kind', 'Deployment')} {ref['name']} "
                    f"is not in namespace {namespace}"
                )
        elif kind in ("Service", "PodDisruptionBudget"):
            selector = spec.get("selector", {}) if kind == "Service" else spec["selector"].get("matchLabels", {})
            if not any(ns == namespace and _selects(selector, labels) for ns, labels in templates):
                found.append(f"{object_name(obj)}: selector {selector} matches no pod template in {namespace}")
        elif kind == "ServiceMonitor":
            found += _service_monitor_problems(objects, obj)
    return found


def _service_monitor_problems(objects: list[dict[str, Any]], monitor: dict[str, Any]) -> list[str]:
    spec, namespace = monitor["spec"], _namespace(monitor)
    if spec.get("namespaceSelector"):
        return [f"{object_name(monitor)}: a namespaceSelector reaches outside the render; not checked here"]
    selector = spec["selector"].get("matchLabels", {})
    services = [
        o
        for o in objects
        if o.get("kind") == "Service"
        and _namespace(o) == namespace
        and _selects(selector, _meta(o).get("labels") or {})
    ]
    if not services:
        return [f"{object_name(monitor)}: selector {selector} matches no Service in namespace {namespace}"]
    found = []
    ports = {p.get("name") for s in services for p in s["spec"]["ports"]}
    for endpoint in spec["endpoints"]:
        if "port" in endpoint and endpoint["port"] not in ports:
            found.append(f"{object_name(monitor)}: endpoint port {endpoint['port']!r} is none of {sorted(ports)}")
        for secret in (endpoint.get("authorization", {}).get("credentials"), endpoint.get("bearerTokenSecret")):
            if secret and _by(objects, "Secret", namespace, secret["name"]) is None:
                found.append(f"{object_name(monitor)}: reads Secret {secret['name']}, not in namespace {namespace}")
    return found


# --- fields an autoscaler owns --------------------------------------------------------------------
def autoscaler_owned_problems(objects: list[dict[str, Any]]) -> list[str]:
    """No scale target sets spec.replicas: the autoscaler owns it, and every apply would reset it."""
    found = []
    for obj in objects:
        if obj.get("kind") in AUTOSCALERS:
            ref = obj["spec"]["scaleTargetRef"]
            kind = ref.get("kind", "Deployment")  # by name alone: a namespace slip is reference_problems' to report
            targets = [o for o in objects if o.get("kind") == kind and _meta(o).get("name") == ref["name"]]
            for target in (t for t in targets if "replicas" in t.get("spec", {})):
                found.append(
                    f"{object_name(target)}: spec.replicas {target['spec']['replicas']} is owned by "
                    f"{object_name(obj)}; each `kubectl apply` would reset the scaled count"
                )
    return found


# --- KServe -----------------------------------------------------------------------------------------
KSERVE_PROTOCOLS = ("v1", "v2")  # what KServe's validateCustomProtocol accepts in PROTOCOL


def kserve_protocol(service: dict[str, Any]) -> str:
    """The protocol KServe derives for a custom predictor (CustomPredictor.GetProtocol): PROTOCOL of the
    transformer-container when collocated, else of the first container; v1 when unset."""
    containers = service["spec"]["predictor"].get("containers", [])
    chosen = next((c for c in containers if c.get("name") == "transformer-container"), containers[0])
    return next((e.get("value", "") for e in chosen.get("env", []) if e["name"] == "PROTOCOL"), "v1")


def kserve_problems(objects: list[dict[str, Any]]) -> list[str]:
    found = []
    for service in (o for o in objects if o.get("kind") == "InferenceService"):
        protocol = kserve_protocol(service)
        if protocol != "v2":
            found.append(
                f"{object_name(service)}: KServe reads protocol {protocol!r} (container env PROTOCOL); the server "
                "speaks v2, and KServe builds v1 paths (/v1/models/...:predict) for anything else"
            )
        if protocol not in KSERVE_PROTOCOLS:
            found.append(f"{object_name(service)}: PROTOCOL {protocol!r} is refused; KServe takes {KSERVE_PROTOCOLS}")
    return found


# --- CRDs -------------------------------------------------------------------------------------------
def needed_crds(objects: list[dict[str, Any]]) -> set[str]:
    """'group/Kind' of every object Kubernetes itself does not serve and the render ships no CRD for."""
    crds = [o["spec"] for o in objects if o.get("kind") == "CustomResourceDefinition"]
    shipped = {f"{crd['group']}/{crd['names']['kind']}" for crd in crds}
    needed = set()
    for obj in objects:
        try:
            kubernetes_validate.validate(obj, KUBERNETES_VERSION, strict=False)
        except kubernetes_validate.SchemaNotFoundError:
            needed.add(f"{obj['apiVersion'].split('/')[0]}/{obj['kind']}")
        except kubernetes_validate.ValidationError:
            pass  # built in (its schema exists); test_every_object_validates reports the field
    return needed - shipped


# --- Knative (KServe Serverless) ------------------------------------------------------------------
# What Knative Serving's field masks keep (knative/serving pkg/apis/serving/fieldmask.go) with its default
# config-features: a field outside these is refused by its webhook.
KNATIVE_POD_FIELDS = {"serviceAccountName", "containers", "volumes", "imagePullSecrets", "enableServiceLinks"}
KNATIVE_CONTAINER_FIELDS = {
    "name",
    "args",
    "command",
    "env",
    "workingDir",
    "envFrom",
    "image",
    "imagePullPolicy",
    "livenessProbe",
    "ports",
    "readinessProbe",
    "resources",
    "securityContext",
    "startupProbe",
    "terminationMessagePath",
    "terminationMessagePolicy",
    "volumeMounts",
}
KNATIVE_SECURITY_FIELDS = {
    "capabilities",
    "readOnlyRootFilesystem",
    "runAsUser",
    "runAsGroup",
    "runAsNonRoot",
    "allowPrivilegeEscalation",
    "seccompProfile",
}
KNATIVE_VOLUME_SOURCES = {"secret", "configMap", "projected", "emptyDir"}  # emptyDir: on by default


def serverless(service: dict[str, Any]) -> bool:
    """KServe's mode for this InferenceService: Serverless (Knative) unless the annotation says otherwise."""
    mode = (_meta(service).get("annotations") or {}).get("serving.kserve.io/deploymentMode", "Serverless")
    return mode == "Serverless"


def knative_problems(objects: list[dict[str, Any]], kserve_fields: set[str]) -> list[str]:
    """Fields of each Serverless InferenceService's predictor that Knative's field masks refuse."""
    found = []
    for service in (o for o in objects if o.get("kind") == "InferenceService" and serverless(o)):
        predictor = service["spec"]["predictor"]
        where = object_name(service)
        if "automountServiceAccountToken" in predictor and predictor["automountServiceAccountToken"] is not False:
            found.append(f"{where}: automountServiceAccountToken may only be false")
        for field in sorted(set(predictor) - KNATIVE_POD_FIELDS - kserve_fields - {"automountServiceAccountToken"}):
            found.append(f"{where}: spec.predictor.{field} is refused by Knative")
        for container in predictor.get("containers", []):
            for field in sorted(set(container) - KNATIVE_CONTAINER_FIELDS):
                found.append(f"{where}: container {container.get('name')}: {field} is refused by Knative")
            security = container.get("securityContext", {})
            for field in sorted(set(security) - KNATIVE_SECURITY_FIELDS):
                found.append(f"{where}: container {container.get('name')}: securityContext.{field} is refused")
            if security.get("capabilities", {}).get("add"):
                found.append(f"{where}: container {container.get('name')}: capabilities.add is refused")
            if len(container.get("ports", [])) > 1:
                found.append(f"{where}: container {container.get('name')}: Knative routes one port only")
        for volume in predictor.get("volumes", []):
            for source in sorted(set(volume) - {"name"} - KNATIVE_VOLUME_SOURCES):
                found.append(f"{where}: volume {volume['name']}: {source} is refused by Knative")
    return found
