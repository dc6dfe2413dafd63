# promtool unit tests of prometheusrule.yaml (`promtool test rules`; tests/test_k8s_manifests.py runs them when
# promtool is on PATH; Debian: `apt-get download prometheus`, the binary is in usr/bin/). Synthetic series, 1/min.
rule_files: [rules.yaml]  # the PrometheusRule's spec, written beside this file by the test
evaluation_interval: 1m
tests:
  - interval: 1m
    input_series:
      - series: 'fishdreamer_cameras_drifted{namespace="fd",pod="a"}'
        values: '0x10 1x20'
      - series: 'fishdreamer_camera_frames_total{namespace="fd",pod="a",fov_source="detected"}'
        values: '0+60x120'
      - series: 'fishdreamer_camera_frames_total{namespace="fd",pod="a",fov_source="fallback"}'
        values: '0+3x80 240+30x40'
    alert_rule_test:
      - eval_time: 12m
        alertname: FishDreamerCameraDrifted
        exp_alerts: []
      - eval_time: 17m
        alertname: FishDreamerCameraDrifted
        exp_alerts:
          - exp_labels: {severity: warning, namespace: fd}
            exp_annotations:
              summary: "1 camera(s) with a moved FoV circle"
              description: "The FoV circle of 1 camera(s) moved past the drift limit. List them with GET /v1/cameras?only=drifted on a fishdreamer pod; after checking the lens, send its next frame with reset_camera=true."
      - eval_time: 75m
        alertname: FishDreamerCameraFallbackRising
        exp_alerts: []
      - eval_time: 110m
        alertname: FishDreamerCameraFallbackRising
        exp_alerts:
          - exp_labels: {severity: warning, namespace: fd}
            exp_annotations:
              summary: "33.33% of camera frames have no FoV border"
              description: "The share of camera frames served with the fallback circle (no fisheye border found: a covered, dead or replaced camera) rose past 20 % and to over twice the previous hour's. List the cameras with GET /v1/cameras?only=not_fisheye on a fishdreamer pod."
  - interval: 1m  # a fleet that always had a high fallback share is not a rising one
    input_series:
      - series: 'fishdreamer_camera_frames_total{namespace="fd",pod="a",fov_source="detected"}'
        values: '0+60x120'
      - series: 'fishdreamer_camera_frames_total{namespace="fd",pod="a",fov_source="fallback"}'
        values: '0+30x120'
    alert_rule_test:
      - eval_time: 110m
        alertname: FishDreamerCameraFallbackRising
        exp_alerts: []
