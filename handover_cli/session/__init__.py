"""The prediction session `predict`, live (`predict --camera/--source`) and `eval --split-by stream` share, below the
stages so none imports another: `classify` (loading a feature model for a `config.PredictConfig`,
`PredictSession`: classify, link context, decide per video, lines and onset events), `extract_options` (the
perception options for a model's pixels), `output` (stdout or a file written whole, annotated frames and mp4s) and
`keep_events` (`--keep-events`: each start's clip as a store)."""
