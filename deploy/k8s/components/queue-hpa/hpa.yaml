# Scale on the queue, with CPU as a second signal. The queue metric comes from prometheus-adapter
# (deploy/k8s/prometheus-adapter): fishdreamer_queue_depth, frames waiting for inference, 1-min average.
# Target 4 per pod = two CPU batches (auto batch 2) waiting. bench/bench_soak.py measured 14.28 frames/s
# sustained with 4 requests in flight (at most 2 waiting while a batch of 2 runs), so more than 4 means
# arrivals outrun the replica; 4 queued frames add about 4 / 14.28 = 0.28 s, and the HPA scales in proportion.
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
    - type: Pods
      pods:
        metric:
          name: fishdreamer_queue_depth
        target:
          type: AverageValue
          averageValue: "4"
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
