"""The MIDA render engine: scene snapshot, GPU resource cache, one frame renderer."""
