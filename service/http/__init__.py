"""The HTTP front ends (FastAPI): our /complete API, KServe v2 over REST, the demo page, HTTP/1.1 guards."""
