"""The transport-neutral core: settings, admission and memory, the batcher, the pipeline, errors, metrics."""
