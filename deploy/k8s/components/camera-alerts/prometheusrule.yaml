# The metrics are fleet aggregates without a per-camera label (a label per camera id would be a series per camera in
# every metric); which cameras an alert is about: GET /v1/cameras?only=drifted or ?only=not_fisheye on a pod.
apiVersion: monitoring.coreos.com/v1
kind: PrometheusRule
metadata:
  name: fishdreamer-camera-health
  labels:
    # kube-prometheus-stack's Prometheus picks rules labelled with its Helm release's name: set yours.
    release: kube-prometheus-stack
spec:
  groups:
    - name: fishdreamer-camera-health
      rules:
        - alert: FishDreamerCameraDrifted
          # a camera's FoV circle moved past camera_drift_px (a knocked or refitted lens); it stays counted until a
          # frame with reset_camera acknowledges the new mounting
          expr: sum by (namespace) (fishdreamer_cameras_drifted) > 0
          for: 5m
          labels:
            severity: warning
          annotations:
            summary: "{{ $value }} camera(s) with a moved FoV circle"
            description: >-
              The FoV circle of {{ $value }} camera(s) moved past the drift limit. List them with
              GET /v1/cameras?only=drifted on a fishdreamer pod; after checking the lens, send its next frame
              with reset_camera=true.
        - alert: FishDreamerCameraFallbackRising
          # more than 20 % of the frames that name a camera found no fisheye border, well above the hour before
          expr: |
            (
              sum by (namespace) (rate(fishdreamer_camera_frames_total{fov_source="fallback"}[10m]))
                / sum by (namespace) (rate(fishdreamer_camera_frames_total[10m]))
            ) > 0.2
            and
            (
              sum by (namespace) (rate(fishdreamer_camera_frames_total{fov_source="fallback"}[10m]))
                / sum by (namespace) (rate(fishdreamer_camera_frames_total[10m]))
            ) > 2 * (
              sum by (namespace) (rate(fishdreamer_camera_frames_total{fov_source="fallback"}[1h] offset 10m))
                / sum by (namespace) (rate(fishdreamer_camera_frames_total[1h] offset 10m))
              or sum by (namespace) (rate(fishdreamer_camera_frames_total[10m])) * 0
            )
          for: 10m
          labels:
            severity: warning
          annotations:
            summary: "{{ $value | humanizePercentage }} of camera frames have no FoV border"
            description: >-
              The share of camera frames served with the fallback circle (no fisheye border found: a covered,
              dead or replaced camera) rose past 20 % and to over twice the previous hour's. List the cameras with
              GET /v1/cameras?only=not_fisheye on a fishdreamer pod.
