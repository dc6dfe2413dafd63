# Scrapes the FishDreamer service's Prometheus endpoint inside the compose network.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: fishdreamer
    metrics_path: /metrics
    static_configs:
      - targets: ["service:8000"]
