# CPU replicas autoscaled on the queue through prometheus-adapter:
#   kubectl apply -k deploy/k8s/prometheus-adapter   (or merge its rules into yours)
#   kubectl apply -k deploy/k8s/overlays/cpu
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
components:
  - ../../components/queue-hpa
  - ../../components/servicemonitor
  - ../../components/cpu
