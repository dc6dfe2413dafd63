# The same two InferenceServices in KServe's Serverless mode (Knative). Knative's field masks
# (knative/serving pkg/apis/serving/fieldmask.go) refuse a container lifecycle (the preStop hook),
# terminationGracePeriodSeconds and, by default, a pod-level securityContext: those are removed, and the
# pod's user, group and seccomp profile move to the container, where Knative accepts them. Knative's
# queue-proxy drains a pod itself and sets its grace period from the revision timeout (300 s by default).
# Needs on the cluster: KServe with Knative Serving (emptyDir volumes on, Knative's default).
#   kubectl apply -k deploy/k8s/kserve-serverless
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../kserve
patches:
  - target:
      kind: InferenceService
    patch: |-
      - op: replace
        path: /metadata/annotations/serving.kserve.io~1deploymentMode
        value: Serverless
      - op: remove
        path: /spec/predictor/terminationGracePeriodSeconds
      - op: remove
        path: /spec/predictor/securityContext
      - op: remove
        path: /spec/predictor/containers/0/lifecycle
      - op: add
        path: /spec/predictor/containers/0/securityContext/runAsNonRoot
        value: true
      - op: add
        path: /spec/predictor/containers/0/securityContext/runAsUser
        value: 10001
      - op: add
        path: /spec/predictor/containers/0/securityContext/runAsGroup
        value: 10001
      - op: add
        path: /spec/predictor/containers/0/securityContext/seccompProfile
        value: {type: RuntimeDefault}
      # Knative's autoscaler scales on requests in flight, not CPU: 4 per pod, the queue target of
      # components/queue-hpa (two CPU batches waiting).
      - op: replace
        path: /spec/predictor/scaleMetric
        value: concurrency
      - op: replace
        path: /spec/predictor/scaleTarget
        value: 4
