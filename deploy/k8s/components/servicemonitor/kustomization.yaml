# For clusters running prometheus-operator (the ServiceMonitor CRD).
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
resources:
  - servicemonitor.yaml
