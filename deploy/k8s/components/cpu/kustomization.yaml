# CPU replicas, sized from bench/bench_soak.py (README "Reliability"): one replica on 2 cores with one
# torch thread sustained 9.26 frames/s; warm idle RSS 490 MiB, 16.83 MiB per request held at 640x480.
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
            # measured bound at 640x480: 490.0 + 16 x 16.83 = 759.3 MiB (peak seen 571.1 MiB)
            memory: 768Mi
          limits:
            cpu: "2"
            # the bound with the footprint scaled to the 2 MP cap (MAX_PIXELS): 490 + 16 x 114 = 2314 MiB
            memory: 2560Mi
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
