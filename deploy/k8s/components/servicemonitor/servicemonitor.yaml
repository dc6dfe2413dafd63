apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: fishdreamer
spec:
  selector:
    matchLabels:
      app.kubernetes.io/component: http
  endpoints:
    - port: http
      path: /metrics
      interval: 15s
      scrapeTimeout: 10s
      # /metrics asks for the key when one is set (service/core/auth.py)
      authorization:
        type: Bearer
        credentials:
          name: fishdreamer-api-key
          key: api-key
