# CPU replicas, sized from bench/bench_soak.py --mix 640x480:1 (docs/deployment.md "Scaling out"): one replica on 2
# cores, default runtime (auto: OpenVINO), one inference thread, sustained 14.28 frames/s; warm idle RSS
# 783.1 MiB, 16.5 MiB per request held at 640x480.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
images:
  - name: fishdreamer-serving
    newTag: cpu
patches:
  - target:
      kind: Deployment
      name: fishdreamer
    patch: |-
      - op: replace
        path: /spec/template/spec/containers/0/resources
        value:
          requests:
            cpu: "2"
            # measured bound at 640x480, default runtime (auto: OpenVINO): 783.1 + 16 x 16.5 = 1047.1 MiB
            memory: 1088Mi
          limits:
            cpu: "2"
            # the bound with the footprint scaled to the 2 MP cap (MAX_PIXELS): 783 + 16 x 114 = 2607 MiB
            memory: 2816Mi
  - target:
      kind: ConfigMap
      name: fishdreamer-settings
    patch: |-
      - op: add
        path: /data/FISHDREAMER_DEVICE
        value: cpu
      - op: add
        path: /data/FISHDREAMER_TORCH_THREADS
        value: "1"
