# REST: KServe routes http://fishdreamer.<namespace>.<domain>/v2/... to port 8000 (`http1`); our own
# POST /complete and /metrics stay on the same port. A predictor container may expose one port only,
# so gRPC is the second InferenceService (inferenceservice-grpc.yaml); deploy the one your clients use.
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: fishdreamer
  annotations:
    serving.kserve.io/deploymentMode: RawDeployment  # plain Deployment + HPA; Knative: deploy/k8s/kserve-serverless
    prometheus.io/scrape: "true"
    prometheus.io/port: "8000"
    prometheus.io/path: /metrics
spec:
  predictor:
    minReplicas: 1
    maxReplicas: 8
    # RawDeployment autoscales on CPU; the queue-driven HPA of overlays/cpu needs the plain Deployment.
    scaleMetric: cpu
    scaleTarget: 80
    terminationGracePeriodSeconds: 75  # > preStop + drain + model grace, as in base/deployment.yaml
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
        args: ["serve", "--grpc-port", "0"]
        env:
          # KServe reads a custom predictor's protocol from PROTOCOL (v1 when absent): v2 makes its
          # InferenceGraph / TrainedModel endpoints /v2/models/<name>/infer, which this server answers.
          - {name: PROTOCOL, value: v2}
          - {name: FISHDREAMER_HTTP_HOST, value: "0.0.0.0"}
          - {name: FISHDREAMER_HTTP_PORT, value: "8000"}
          - {name: FISHDREAMER_DEVICE, value: cpu}
          - {name: FISHDREAMER_TORCH_THREADS, value: "1"}
          - {name: FISHDREAMER_MAX_QUEUE, value: "16"}
          - {name: FISHDREAMER_STREAM_MAX_IN_FLIGHT, value: "16"}  # one stream may hold the whole queue
          - {name: FISHDREAMER_MAX_PIXELS, value: "2097152"}
          - {name: FISHDREAMER_DRAIN_TIMEOUT_S, value: "30"}
          - {name: FISHDREAMER_LOG_FORMAT, value: json}
          - {name: FISHDREAMER_CACHE, value: /cache}
        ports:
          - name: http1
            containerPort: 8000
            protocol: TCP
        startupProbe:
          httpGet: {path: /healthz, port: 8000}
          periodSeconds: 5
          failureThreshold: 24
        livenessProbe:
          httpGet: {path: /healthz, port: 8000}
          periodSeconds: 10
          timeoutSeconds: 5
        readinessProbe:
          httpGet: {path: /readyz, port: 8000}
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
