"""The live path, `handover predict --camera/--source`: `sources` (a camera, a stream or a video file, and the
newest-frame hand-over from the reading thread), `pipeline` (the loop with bounded latency, its options and
profiles), `preview` (the annotated frames as an MJPEG page on 127.0.0.1) and `stops` (SIGTERM as a stop, set
before the command's imports)."""
