# CPU replicas on a bare cluster: built-in kinds only (no prometheus-operator, KEDA or adapter CRDs),
# autoscaled on CPU. Needs metrics-server for the HPA to act; without it the Deployment stays at 2.
# Pods keep their prometheus.io/scrape annotations for an annotation-discovering Prometheus.
#   kubectl apply -k deploy/k8s/overlays/bare
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
# Here, not only in base: base's namespace and labels reach base's objects only, not the components'.
namespace: fishdreamer
labels:
  - pairs:
      app.kubernetes.io/name: fishdreamer
      app.kubernetes.io/part-of: fishdreamer-serving
resources:
  - ../../base
components:
  - ../../components/cpu-hpa
  - ../../components/cpu
