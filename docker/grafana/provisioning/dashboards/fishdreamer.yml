# Loads every dashboard JSON in the mounted folder (docker/grafana/dashboards).
apiVersion: 1
providers:
  - name: fishdreamer
    folder: FishDreamer
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
