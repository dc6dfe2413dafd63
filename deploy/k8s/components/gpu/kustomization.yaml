# One NVIDIA GPU per replica (the image built with --build-arg VARIANT=cuda). Not measured on a GPU
# here: the memory and CPU figures are starting points; batch 8 is the service's CUDA default.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
images:
  - name: fishdreamer-serving
    newTag: cuda
patches:
  - target:
      kind: Deployment
      name: fishdreamer
    patch: |-
      - op: replace
        path: /spec/template/spec/containers/0/resources
        value:
          requests:
            cpu: "4"
            memory: 4Gi
            nvidia.com/gpu: 1
          limits:
            memory: 8Gi
            nvidia.com/gpu: 1
      - op: add
        path: /spec/template/spec/tolerations
        value:
          - key: nvidia.com/gpu
            operator: Exists
            effect: NoSchedule
  - target:
      kind: ConfigMap
      name: fishdreamer-settings
    patch: |-
      - op: add
        path: /data/FISHDREAMER_DEVICE
        value: cuda
      - op: replace
        path: /data/FISHDREAMER_MAX_QUEUE
        value: "64"
  # Batches of 8: two waiting batches per replica, as on the CPU.
  - target:
      kind: HorizontalPodAutoscaler
      name: fishdreamer
    patch: |-
      - op: replace
        path: /spec/metrics/0/pods/target/averageValue
        value: "16"
