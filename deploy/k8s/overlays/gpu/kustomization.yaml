# One GPU per replica (image tag cuda), autoscaled on the queue through prometheus-adapter. Needs on the
# cluster what overlays/cpu needs, plus GPU nodes with the NVIDIA device plugin (nvidia.com/gpu).
#   kubectl apply -k deploy/k8s/overlays/gpu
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
  - ../../components/queue-hpa  # before gpu: gpu retargets this HPA
  - ../../components/servicemonitor
  - ../../components/gpu
