"""The edge service: jitter buffer, world-model wire format, the pipeline step."""
