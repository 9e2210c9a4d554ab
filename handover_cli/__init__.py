"""Recognise human-to-robot handover gestures from single RGB images.

The command line `handover` (`cli`; `__main__` runs it for `python -m handover_cli`) is a thin layer over the
library: `stages` (one function per command), `perception` (the three models), `learning` (features,
classifiers, splits and scores), `labels` (label sources, the journal, the browser labeller), `live` (the live
camera path of `predict`), `render` (overlays, skeleton images, plots), `schemas` (every artifact's pydantic
model) and `io` (atomic files, frame sources, videos). Beside them: `config` (every setting as a pydantic
model), `errors` (the user-facing errors and their exit codes), `console` (progress and tables on stderr),
`devices` (the one device resolver), `datasets` (the dataset registry and its fetch), `vocab` (COCO names,
keypoints, skeleton edges), `selection` (which box is the object, the person, the face), `shards` (`--shard
K/N` and the blocks Ray workers take) and `loopback` (which requests the local web servers answer); `dev`
(synthetic stores, the demo, the docs' reference) uses the rest and nothing uses it. ARCHITECTURE.md has a row
per module.
"""

__version__ = "0.1.0"
