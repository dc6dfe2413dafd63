# Node drains and upgrades take one replica at a time; the rest keep serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: fishdreamer
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/component: server
