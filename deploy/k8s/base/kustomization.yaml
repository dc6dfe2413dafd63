# The online service, transport- and hardware-neutral: render an overlay (overlays/cpu, overlays/gpu,
# overlays/keda), not this directory, so the image, resources and autoscaler are filled in.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: fishdreamer
labels:
  - pairs:
      app.kubernetes.io/name: fishdreamer
      app.kubernetes.io/part-of: fishdreamer-serving
    includeSelectors: true
resources:
  - namespace.yaml
  - serviceaccount.yaml
  - configmap.yaml
  - secret.yaml
  - deployment.yaml
  - service-http.yaml
  - service-grpc.yaml
  - poddisruptionbudget.yaml
