apiVersion: apps/v1
kind: Deployment
metadata:
  name: fishdreamer
spec:
  # No replicas: the HorizontalPodAutoscaler / ScaledObject owns the count, and a replicas field here
  # would reset a scaled-out Deployment on every `kubectl apply` (a new Deployment starts at 1).
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0  # a replica leaves only after its successor is ready (warm-up included)
  selector:
    matchLabels:
      app.kubernetes.io/component: server
  template:
    metadata:
      labels:
        app.kubernetes.io/component: server
      annotations:
        # For a Prometheus that discovers pods by annotation (no prometheus-operator); with an API key
        # set, /metrics needs it too: use the ServiceMonitor (components/servicemonitor) instead.
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      serviceAccountName: fishdreamer
      automountServiceAccountToken: false
      # > preStop sleep (10) + drain_timeout_s (30) + model grace max(5, drain_timeout_s) (30): the
      # service's own longest exit path (service/cli/serve_commands.py) ends before the SIGKILL.
      terminationGracePeriodSeconds: 75
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001  # the image's USER (Dockerfile)
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/component: server
      containers:
        - name: fishdreamer
          image: fishdreamer-serving  # tag set by components/cpu or components/gpu
          imagePullPolicy: IfNotPresent
          args: ["serve"]  # the image's ENTRYPOINT is `fishdreamer`
          envFrom:
            - configMapRef:
                name: fishdreamer-settings
          env:
            - name: FISHDREAMER_API_KEY
              valueFrom:
                secretKeyRef:
                  name: fishdreamer-api-key
                  key: api-key
                  optional: true
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          # Liveness = the process answers (/healthz); it never depends on the model, so a slow
          # batch cannot get the pod killed. /healthz answers as soon as the listeners are up, before
          # the model loads (that runs in the background), so the startup probe covers only the
          # process start (imports, binding); readiness (/readyz) is what waits for load and warm-up.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 24  # 120 s to start and listen (the image HEALTHCHECK's start period)
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          # Readiness = warmed up, not stalled, not draining (/readyz; gRPC health follows the same state).
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          lifecycle:
            # SIGTERM closes the listeners at once; keep serving while endpoint removal reaches every
            # kube-proxy and load balancer, so no new connection lands on a closed port.
            preStop:
              exec:
                command: ["sleep", "10"]
          resources: {}  # set by components/cpu or components/gpu
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: cache
              mountPath: /cache
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: cache  # ONNX export cache (FISHDREAMER_CACHE)
          emptyDir:
            sizeLimit: 1Gi
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
