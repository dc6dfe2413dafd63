# CPU only, for a cluster without Prometheus: metrics-server's CPU figure (built into most distributions).
# Same bounds and pacing as components/queue-hpa, whose queue signal needs prometheus-adapter.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: fishdreamer
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: fishdreamer
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 80
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Percent
          value: 100
          periodSeconds: 30
    scaleDown:
      # a new replica needs its warm-up before it takes load: do not flap
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
