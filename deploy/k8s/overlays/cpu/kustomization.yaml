# CPU replicas autoscaled on the queue through prometheus-adapter. Needs on the cluster: prometheus-operator
# (ServiceMonitor CRD) and a Prometheus that selects this ServiceMonitor, prometheus-adapter serving the rule
# in deploy/k8s/prometheus-adapter, and metrics-server (the HPA's CPU metric).
#   kubectl apply -k deploy/k8s/prometheus-adapter   (or merge its rules into yours)
#   kubectl apply -k deploy/k8s/overlays/cpu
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
  - ../../components/queue-hpa
  - ../../components/servicemonitor
  - ../../components/cpu
