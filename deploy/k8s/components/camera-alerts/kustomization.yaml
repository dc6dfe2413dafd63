# Alerts on camera health (service/core/cameras.py), for clusters running prometheus-operator (the PrometheusRule CRD)
# whose Prometheus scrapes the service (the servicemonitor component). Optional: add it to an overlay's components:
#   components:
#     - ../../components/servicemonitor
#     - ../../components/camera-alerts
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
resources:
  - prometheusrule.yaml
