"""How the decision ends when an offer ends, on the one kwan2020 video that holds both (video 13: an offer, then
none from 18.0 s): a model trained with `train`'s defaults on the other 24 videos, video 13 classified alone as
`predict` classifies a video.

    .venv/bin/python benchmarks/offer_end.py [--store PATH] [--seeds 0 1 2]

Prints the labelled end (the first frame labelled 0) and the frames after it without a detected object; per
training seed, when the decision turned off and the starts after the end; then the frames around the end (time,
label, object seen, probability, decision) for the first seed.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

from handover_cli import api
from handover_cli.io.store import atomic_write_json
from handover_cli.labels.book import open_store
from handover_cli.learning.detections import has_object
from handover_cli.learning.methods import load_predictor
from handover_cli.learning.timeline import DEFAULT_FRAME_RATE, fill_times
from handover_cli.schemas import FeatureStore
from handover_cli.stages.evaluate_streams import classify_stream

STORES = [Path("datasets/kwan2020/post_processing.json"), Path("../shared/datasets/kwan2020/post_processing.json")]
VIDEO = "video_13_ml.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=next((p for p in STORES if p.exists()), STORES[-1]))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = parser.parse_args()
    if not args.store.exists():
        sys.exit(f"{args.store}: not found; run `handover datasets fetch kwan2020`")
    store = open_store(args.store)
    records = [r for r in store.frames if r.ok and r.label is not None]
    fill_times(records, DEFAULT_FRAME_RATE)
    video = sorted((r for r in records if r.video_name == VIDEO), key=lambda r: r.frame)
    # the offer ends at the first frame labelled 0 after it, as the stream protocol times an end
    end = next(after.time_s for r, after in zip(video, video[1:], strict=False) if r.label == 1 and after.label == 0)
    missing = [f"{r.time_s:.1f}" for r in video if r.time_s >= end and not has_object(r)]
    print(f"{VIDEO}: offer ends at {end:.1f} s of {video[-1].time_s:.1f}; object missing after it at {missing} s")
    print(f"CPU {torch.backends.cpu.get_cpu_capability()}\n")
    print("| seed | decision off at | off delay after the labelled end | starts after the end |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="offer-end-") as scratch:
        base = Path(scratch) / "train.json"
        atomic_write_json(base, FeatureStore(meta=store.meta, frames=[r for r in records if r.video_name != VIDEO]))
        traces = []
        for seed in args.seeds:
            api.train(base, Path(scratch) / f"seed{seed}", api.TrainConfig(seed=seed), progress=False)
            trace = classify_stream(load_predictor(Path(scratch) / f"seed{seed}"), video, [VIDEO] * len(video))
            traces.append(trace)
            ends = [trace.times[i] for i in trace.ends if trace.times[i] > end - 1e-6]
            starts = [f"{trace.times[i]:.1f}" for i in trace.starts if trace.times[i] > end + 1e-6]
            off = f"{ends[0]:.1f} s" if ends else "never"
            delay = f"{ends[0] - end:.1f} s" if ends else "-"
            print(f"| {seed} | {off} | {delay} | {', '.join(starts) or 'none'} |")
    print("\n| time s | label | object seen | probability | decision |\n|---|---|---|---|---|")
    trace = traces[0]
    for record, probability, decision in zip(video, trace.probabilities, trace.decisions, strict=True):
        if end - 2 <= record.time_s <= end + 12:
            visible = int(has_object(record))
            print(f"| {record.time_s:.1f} | {record.label} | {visible} | {probability:.2f} | {decision} |")


if __name__ == "__main__":
    main()
