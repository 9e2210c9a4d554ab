"""From feature-store records to a trained, scored classifier: `choices` (the names `train` and `eval` accept, light
enough for `--help`), `features` (the representation registry) with `body_features` (ours), `extra_features` (the
extras of realtime stores) and `detections` (what they read from a record), `inputs` (ablations, temporal context,
mirroring), `windows` (decision windows over a frame and those before it, `--window`), `methods` (the registry of
fits, each deciding its window as `train` does: `mlp`, `sklearn_methods`, `image_methods` over `image_settings`,
`image_nets` and `image_pixels`) and `load_predictor`, `fitting` (what `train` and `eval` share: the frames a store
gives to learn from, the fit by method name, the run folder check), `option_values` (option values into one
TrainConfig; the recipes and defaults are `config`'s), `splits` and `metrics` (how `eval` cuts and scores),
`temporal` (per-video decision rules and onset events for `predict`), `timeline` (a time on every frame), `streams`
(held-out videos spliced into streams and judged by their events), `stream_scores` (their headline scores and
intervals over recordings) and `decisions` (the window and rule a model carries, chosen on streams of training
videos). Reads records (`fitting`: the stores it is given), never files of its own choosing."""
