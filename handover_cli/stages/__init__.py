"""One module per pipeline stage, each the library function a command calls (and tests call directly): `slice`,
`extract`, `label`, `train`, `evaluate`, `predict`, and beside the pipeline `render_skeleton` and
`finetune_detector`; a stage too large for one module keeps its parts beside it under its name (`extract_config`,
`extract_resume`, `extract_summary`, `extract_ray` and `extract_ray_connect` for `--ray`; `predict_session`,
`predict_output`; `evaluate_streams` for `eval --split-by stream`; `finetune_coco`, `finetune_model`), and `merge`
joins the stores of an extract run's `--shard K/N` parts. A stage reads and writes the typed artifacts of
`schemas` through `io` and uses `perception`, `labels`, `learning` and `render` for the work; `evaluate` fits as
`train` does and `predict` perceives as `extract` does, by calling them."""
