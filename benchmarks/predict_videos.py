"""Per-frame cost of `PredictSession.classify_next` (the live path, and predict of images and videos) as the number
of videos seen grows: it should stay flat, since a frame walks only its own video's chain and at most
`session.classify.MAX_VIDEOS` videos keep a state.

An hgb model with a 10-frame window over a 2-frame context is trained on a synthetic store; then videos of
`--frames` frames each are fed one frame at a time, and the mean time of a frame is printed each time the number of
videos seen passes a mark.

    .venv/bin/python benchmarks/predict_videos.py [--videos 8000] [--frames 2]

One line per mark: `after N videos: X ms/frame`, and the CPU capability first.
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from handover_cli.config import PredictConfig  # noqa: E402
from handover_cli.console import QUIET  # noqa: E402
from handover_cli.dev.synthetic import synthetic_store  # noqa: E402
from handover_cli.learning.fitting import fit_method  # noqa: E402
from handover_cli.learning.option_values import make_config  # noqa: E402
from handover_cli.session.classify import PredictSession  # noqa: E402

MARKS = (1000, 2000, 4000, 8000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--videos", type=int, default=8000)
    parser.add_argument("--frames", type=int, default=2, help="frames per video")
    args = parser.parse_args()
    print(f"cpu capability: {torch.backends.cpu.get_cpu_capability()}")
    store = synthetic_store(4, 20, seed=0)
    records = [record for record in store.frames if record.ok and record.label is not None]
    config = make_config(method="hgb", window=10, context=2)
    predictor = fit_method(records, config, Path("."), QUIET)
    template = [record for record in store.frames if record.ok][: args.frames]
    with tempfile.TemporaryDirectory() as folder:
        session = PredictSession(predictor, PredictConfig(model=Path(folder), features=False), io.StringIO(), None)
        started, timed = time.perf_counter(), 0
        for video in range(1, args.videos + 1):
            for record in template:
                session.classify_next(record.model_copy(update={"video_name": f"v{video}"}), events=True)
                timed += 1
            if video in MARKS:
                elapsed = time.perf_counter() - started
                print(f"after {video} videos: {1000 * elapsed / timed:.2f} ms/frame", flush=True)
                started, timed = time.perf_counter(), 0


if __name__ == "__main__":
    main()
