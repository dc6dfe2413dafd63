# CPU replicas autoscaled by KEDA (no prometheus-adapter needed):
#   kubectl apply -k deploy/k8s/overlays/keda
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
components:
  - ../../components/servicemonitor
  - ../../components/cpu
  - ../../components/keda
