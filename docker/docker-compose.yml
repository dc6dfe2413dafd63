# The demo stack: the service, Prometheus scraping it, Jaeger receiving its traces, Grafana showing both, and a
# fleet client feeding it.
#   docker compose -f docker/docker-compose.yml up
#   http://localhost:8000   demo page, /docs, /metrics     localhost:50051  gRPC (fishdreamer.v1)
#   http://localhost:9090   Prometheus                     http://localhost:3000  Grafana (anonymous viewer)
#   http://localhost:16686  Jaeger (traces of every request: one span per stage, batches linked)

# Both the service and the fleet client run this image; building it in each (cached) means
# nothing is ever pulled under a local-only tag.
x-fishdreamer-image: &fishdreamer-image
  build:
    context: ..
    dockerfile: Dockerfile
    args:
      VARIANT: cpu
  image: fishdreamer-serving:cpu

services:
  service:
    <<: *fishdreamer-image
    environment:
      FISHDREAMER_LOG_FORMAT: json
      # Tracing is off unless OTEL_* asks for it (service/core/tracing.py): here every request goes to Jaeger.
      OTEL_TRACES_EXPORTER: otlp
      OTEL_EXPORTER_OTLP_ENDPOINT: http://jaeger:4318
      OTEL_SERVICE_NAME: fishdreamer-serving
    ports:
      - "8000:8000"
      - "50051:50051"
    # The image's HEALTHCHECK polls /readyz, so dependants wait for warm-up, not just a started process.
    restart: unless-stopped
    stop_grace_period: 40s

  prometheus:
    image: prom/prometheus:v3.5.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.retention.time=2d
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"
    depends_on:
      - service
    restart: unless-stopped

  # Jaeger v2 all-in-one: OTLP/HTTP on 4318 (the service exports there), the UI and query API on 16686.
  jaeger:
    image: jaegertracing/jaeger:2.6.0
    ports:
      - "16686:16686"
    restart: unless-stopped

  grafana:
    image: grafana/grafana:11.6.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/fishdreamer.json
      GF_ANALYTICS_REPORTING_ENABLED: "false"
      GF_ANALYTICS_CHECK_FOR_UPDATES: "false"
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports:
      - "3000:3000"
    depends_on:
      - prometheus
      - jaeger
    restart: unless-stopped

  # Streams the bundled sample frames over gRPC CompleteStream once the service reports ready. Its outputs go to
  # the named volume fleet-out, which outlives the container (`docker compose down` keeps it; `down -v` drops it):
  #   docker compose -f docker/docker-compose.yml cp fleet-client:/out ./fleet-out
  fleet-client:
    <<: *fishdreamer-image
    command: ["batch", "/samples", "--grpc", "service:50051", "--out", "/out"]
    volumes:
      - fleet-out:/out
    depends_on:
      service:
        condition: service_healthy
    restart: "no"

volumes:
  fleet-out: {}
