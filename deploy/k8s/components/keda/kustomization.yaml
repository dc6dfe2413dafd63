# KEDA instead of HPA + prometheus-adapter: KEDA queries Prometheus itself and owns the HPA it makes.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
resources:
  - scaledobject.yaml
