# The custom-metrics rule that serves fishdreamer_queue_depth to the HPA (components/queue-hpa).
# For the prometheus-community/prometheus-adapter chart, put the list under `rules.custom` in its values
# instead; to use this ConfigMap, point the adapter at it (--config=/etc/adapter/config.yaml).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: monitoring  # where prometheus-adapter runs (it must exist already: the adapter's own)
labels:
  - pairs:
      app.kubernetes.io/name: fishdreamer
      app.kubernetes.io/part-of: fishdreamer-serving
generatorOptions:
  disableNameSuffixHash: true
configMapGenerator:
  - name: prometheus-adapter-fishdreamer
    files:
      - config.yaml=rules.yaml
