# Traces of the service (OTLP to Jaeger); the dashboard's "Traces" link opens them in Explore.
apiVersion: 1
datasources:
  - name: Jaeger
    uid: jaeger
    type: jaeger
    access: proxy
    url: http://jaeger:16686
    editable: false
