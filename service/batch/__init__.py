"""Fleet batch: the service's stages as a Ray Data job (``fishdreamer batch --engine ray``)."""
