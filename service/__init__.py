"""Transport and operations around the FishDreamer model: settings, batching, HTTP, gRPC, CLI."""
