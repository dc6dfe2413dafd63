# HTTP/1.1: kube-proxy spreads connections, and clients open many, so requests spread too.
apiVersion: v1
kind: Service
metadata:
  name: fishdreamer-http
  labels:
    app.kubernetes.io/component: http
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
      appProtocol: http
