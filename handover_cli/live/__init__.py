"""The live path: camera and stream input with bounded latency (`handover predict --camera/--source`)."""
