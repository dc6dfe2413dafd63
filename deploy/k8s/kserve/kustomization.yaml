# FishDreamer as a KServe InferenceService (custom predictor: our image, unchanged). It speaks the Open
# Inference Protocol v2 (REST /v2/... on the HTTP port, inference.GRPCInferenceService on gRPC), so
# KServe's clients, tritonclient and gateways reach it as any v2 model server.
#   kubectl apply -k deploy/k8s/kserve
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: fishdreamer
resources:
  - inferenceservice.yaml
  - inferenceservice-grpc.yaml
