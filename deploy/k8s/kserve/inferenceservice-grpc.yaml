# gRPC: KServe routes HTTP/2 to the port named `h2c` (50051), where inference.GRPCInferenceService,
# fishdreamer.v1.FishDreamer, health and reflection are served. Readiness is the gRPC health service.
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: fishdreamer-grpc
  annotations:
    serving.kserve.io/deploymentMode: RawDeployment
spec:
  predictor:
    minReplicas: 1
    maxReplicas: 8
    scaleMetric: cpu
    scaleTarget: 80
    terminationGracePeriodSeconds: 75
    securityContext:
      runAsNonRoot: true
      runAsUser: 10001
      runAsGroup: 10001
      fsGroup: 10001
      seccompProfile:
        type: RuntimeDefault
    containers:
      - name: kserve-container
        image: fishdreamer-serving:cpu
        args: ["serve", "--http-port", "0"]
        env:
          # KServe reads a custom predictor's protocol from PROTOCOL (v1 when absent): v2 makes its
          # InferenceGraph / TrainedModel endpoints /v2/models/<name>/infer, which this server answers.
          - {name: PROTOCOL, value: v2}
          - {name: FISHDREAMER_GRPC_HOST, value: "0.0.0.0"}
          - {name: FISHDREAMER_GRPC_PORT, value: "50051"}
          - {name: FISHDREAMER_DEVICE, value: cpu}
          - {name: FISHDREAMER_TORCH_THREADS, value: "1"}
          - {name: FISHDREAMER_MAX_QUEUE, value: "16"}
          - {name: FISHDREAMER_STREAM_MAX_IN_FLIGHT, value: "16"}  # one stream may hold the whole queue
          - {name: FISHDREAMER_MAX_PIXELS, value: "2097152"}
          - {name: FISHDREAMER_DRAIN_TIMEOUT_S, value: "30"}
          - {name: FISHDREAMER_LOG_FORMAT, value: json}
          - {name: FISHDREAMER_CACHE, value: /cache}
        ports:
          - name: h2c
            containerPort: 50051
            protocol: TCP
        # No HTTP port here: the kubelet's own gRPC probe asks grpc.health.v1.Health, which reports
        # SERVING only when warmed up and not stalled or draining (readiness). Liveness is "the port
        # accepts", so a stalled batch takes the pod out of rotation without getting it killed.
        startupProbe:
          grpc: {port: 50051}
          periodSeconds: 5
          failureThreshold: 24
        livenessProbe:
          tcpSocket: {port: 50051}
          periodSeconds: 10
          timeoutSeconds: 5
        readinessProbe:
          grpc: {port: 50051, service: fishdreamer.v1.FishDreamer}
          periodSeconds: 5
          timeoutSeconds: 3
        lifecycle:
          preStop:
            exec:
              command: ["sleep", "10"]
        resources:
          requests: {cpu: "2", memory: 1088Mi}
          limits: {cpu: "2", memory: 2816Mi}
        securityContext:
          allowPrivilegeEscalation: false
          readOnlyRootFilesystem: true
          capabilities:
            drop: ["ALL"]
        volumeMounts:
          - {name: cache, mountPath: /cache}
          - {name: tmp, mountPath: /tmp}
    volumes:
      - name: cache
        emptyDir: {sizeLimit: 1Gi}
      - name: tmp
        emptyDir: {sizeLimit: 256Mi}
