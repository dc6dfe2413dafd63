"""The gRPC front ends (grpc.aio): fishdreamer.v1, KServe v2 over gRPC, health, reflection and call limits."""
