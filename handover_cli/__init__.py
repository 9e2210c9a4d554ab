"""Recognise human-to-robot handover gestures from single RGB images.

The command line `handover` (`cli`; `__main__` runs it for `python -m handover_cli`) and the Python API (`api`: one
function per command, for notebooks) are thin layers over the library: `stages` (one function per command, the live
camera path of `predict` among them), `session` (the prediction session `predict`, live and `eval` share),
`perception` (the three models), `learning` (features, classifiers, splits and scores), `labels` (label sources, the
journal, the browser labeller), `render` (overlays, skeleton images, plots), `schemas` (every artifact's pydantic
model) and `io` (atomic files, frame sources, videos). Beside them: `config` (every setting as a pydantic model,
with the command line's defaults), `errors` (the user-facing errors and their exit codes), `console` (progress and
tables on stderr), `devices` (the one device resolver), `datasets` (the dataset registry and its fetch), `vocab`
(COCO names, keypoints, skeleton edges), `selection` (which box is the object, the person, the face) and `loopback`
(which requests the local web servers answer); `dev` (synthetic stores, the demo, the docs' reference) uses the rest
and nothing uses it. ARCHITECTURE.md has a row per module.
"""

import os

__version__ = "0.1.0"

# torch's OpenMP threads otherwise spin while they wait for each other: beside any other busy process (a robot's
# other software, a second job) a thread that lost its core stalls every convolution, and 2 threads on 2 shared
# cores ran realtime's models 3.5x slower than 1 thread (0.86 against 0.25 s a frame passive; docs/benchmarks.md).
# Read once, when torch loads; a value already set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
