"""From feature-store records to a trained, scored classifier: `catalog` (the names `train` and `eval` accept, light
enough for `--help`), `features` (the representation registry) with `body_features` (ours) and `detections` (what
they read from a record), `inputs` (ablations, temporal context, mirroring), `windows` (decision windows over a
frame and those before it, `--window`), `methods` (the registry of fits: `mlp`, `sklearn_methods`, `image_methods`
over `image_settings`, `image_nets` and `image_pixels`) and `load_predictor`, `presets` (named recipes into one
TrainConfig), `splits` and `metrics` (how `eval` cuts and scores), and `temporal` (per-video smoothing and onset
events for `predict`). Reads records, never files of its own choosing."""
