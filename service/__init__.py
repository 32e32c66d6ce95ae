"""The M2DA inference service: Zenoh transport, frame assembly and batching around
`m2da.pipeline.DrivePipeline`."""
