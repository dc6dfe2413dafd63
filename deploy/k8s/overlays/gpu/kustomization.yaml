# One GPU per replica (image tag cuda), autoscaled on the queue through prometheus-adapter:
#   kubectl apply -k deploy/k8s/overlays/gpu
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
components:
  - ../../components/queue-hpa  # before gpu: gpu retargets this HPA
  - ../../components/servicemonitor
  - ../../components/gpu
