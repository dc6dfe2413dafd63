# gRPC is HTTP/2: one long-lived connection per client, so a ClusterIP balances clients, not requests.
# Balance requests either in the client (round_robin over the headless Service's pod addresses:
# target "dns:///fishdreamer-grpc-headless.fishdreamer.svc.cluster.local:50051") or with an L7 proxy
# or mesh (Envoy, Istio, Linkerd read appProtocol: grpc).
apiVersion: v1
kind: Service
metadata:
  name: fishdreamer-grpc
  labels:
    app.kubernetes.io/component: grpc
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
---
apiVersion: v1
kind: Service
metadata:
  name: fishdreamer-grpc-headless
  labels:
    app.kubernetes.io/component: grpc
spec:
  clusterIP: None  # DNS answers every ready pod's address: client-side round_robin
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
