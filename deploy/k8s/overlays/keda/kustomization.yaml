# CPU replicas autoscaled by KEDA (no prometheus-adapter). Needs on the cluster: KEDA (ScaledObject CRD; it
# serves the CPU metric through metrics-server), prometheus-operator (ServiceMonitor CRD) and a Prometheus at
# the ScaledObject's serverAddress that selects this ServiceMonitor.
#   kubectl apply -k deploy/k8s/overlays/keda
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
# Here, not only in base: base's namespace and labels reach base's objects only, not the components'.
namespace: fishdreamer
labels:
  - pairs:
      app.kubernetes.io/name: fishdreamer
      app.kubernetes.io/part-of: fishdreamer-serving
  # kube-prometheus-stack's Prometheus picks ServiceMonitors labelled with its Helm release's name: set yours.
  - pairs:
      release: kube-prometheus-stack
    fields:
      - kind: ServiceMonitor
        path: metadata/labels
        create: true
resources:
  - ../../base
components:
  - ../../components/servicemonitor
  - ../../components/cpu
  - ../../components/keda
