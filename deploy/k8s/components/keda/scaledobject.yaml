# The same signals and targets as components/queue-hpa: the queue (4 frames per replica, two CPU
# batches; see hpa.yaml for why), then CPU. KEDA divides the query's total by the replica count.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: fishdreamer
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: fishdreamer
  minReplicaCount: 2
  maxReplicaCount: 20
  pollingInterval: 15
  cooldownPeriod: 300
  advanced:
    horizontalPodAutoscalerConfig:
      behavior:
        scaleDown:
          stabilizationWindowSeconds: 300
  triggers:
    - type: prometheus
      metadata:
        # where your Prometheus answers; prometheus-operator's default service name
        serverAddress: http://prometheus-operated.monitoring.svc:9090
        # one value per pod before the sum: a pod scraped twice (ServiceMonitor and annotations) counts once;
        # the namespace is the overlay's (change both together)
        query: sum(max by (pod) (avg_over_time(fishdreamer_queue_depth{namespace="fishdreamer"}[1m])))
        threshold: "4"
    - type: cpu
      metricType: Utilization
      metadata:
        value: "80"
