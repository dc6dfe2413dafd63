# FishDreamer as a KServe InferenceService (custom predictor: our image, unchanged). It speaks the Open
# Inference Protocol v2 (REST /v2/... on the HTTP port, inference.GRPCInferenceService on gRPC), so
# KServe's clients, tritonclient and gateways reach it as any v2 model server. Needs on the cluster: KServe
# (InferenceService CRD) with RawDeployment mode; it creates the namespace itself.
#   kubectl apply -k deploy/k8s/kserve
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: fishdreamer
labels:
  - pairs:
      app.kubernetes.io/name: fishdreamer
      app.kubernetes.io/part-of: fishdreamer-serving
resources:
  - namespace.yaml  # the same Namespace as base's: apply either, or both
  - inferenceservice.yaml
  - inferenceservice-grpc.yaml
