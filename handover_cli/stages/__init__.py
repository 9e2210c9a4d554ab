"""One module per pipeline stage, each the library function a command calls (and tests call directly): `slice`,
`extract`, `label`, `train`, `evaluate`, `predict`, and beside the pipeline `render_skeleton` and
`finetune_detector`; a stage too large for one module keeps its parts beside it under its name (`evaluate_folds` for
eval's fits side by side, `evaluate_streams` for `eval --split-by stream`, `evaluate_seeds` for `eval --seeds`;
`finetune_coco`, `finetune_model`), or, when it has many, is a package: `extract/` (its plan, loop, resume, summary,
`--ray`, `--shard` and `merge`) and `live/` (`predict --camera/--source`: sources, the bounded-latency loop, the
preview). A stage reads and writes the typed artifacts of `schemas` through `io` and uses `perception`, `labels`,
`learning` and `render` for the work; no stage imports another (`tests/test_layout.py`): what several share is below
them, the prediction session in `handover_cli.session` and the fitting in `learning.fitting`, except `extract`'s
loop, which `predict` and `live` perceive through."""
