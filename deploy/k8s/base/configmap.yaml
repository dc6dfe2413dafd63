# Service settings as FISHDREAMER_* variables (service/core/settings.py; `fishdreamer serve --help` lists all).
apiVersion: v1
kind: ConfigMap
metadata:
  name: fishdreamer-settings
data:
  FISHDREAMER_HTTP_HOST: "0.0.0.0"
  FISHDREAMER_HTTP_PORT: "8000"
  FISHDREAMER_GRPC_HOST: "0.0.0.0"
  FISHDREAMER_GRPC_PORT: "50051"
  # Admission bound: peak memory <= idle + MAX_QUEUE x per-request footprint (bench/bench_soak.py).
  FISHDREAMER_MAX_QUEUE: "16"
  # One CompleteStream may hold the whole queue, no more (the default 32 > 16 is clamped, with a warning).
  FISHDREAMER_STREAM_MAX_IN_FLIGHT: "16"
  # Frames up to 2 MP (1920x1080 fits); the memory limit below is sized for this cap.
  FISHDREAMER_MAX_PIXELS: "2097152"
  # terminationGracePeriodSeconds in deployment.yaml must exceed preStop + drain + model grace.
  FISHDREAMER_DRAIN_TIMEOUT_S: "30"
  FISHDREAMER_LOG_FORMAT: "json"
  # The read-only root filesystem leaves this emptyDir as the only place for the ONNX export cache.
  FISHDREAMER_CACHE: "/cache"
