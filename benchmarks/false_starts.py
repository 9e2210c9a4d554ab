"""The loop that learns from its own false starts (`predict --keep-events`, then `train BASE CLIPS...`), measured on
the authors' released store (kwan2020) as a deployment: the same rooms and people, frames the model has not seen.

    .venv/bin/python benchmarks/false_starts.py [--store PATH] [--seeds 0] [--splits 5] [--weight 2 ...]
        [--folds 0 1 ...] [--save OUTCOMES.json]
    .venv/bin/python benchmarks/false_starts.py --pool OUTCOMES.json ...    (runs of other folds, pooled)

For each by-video outer fold (`learning.splits.video_splits`, as `eval --split-by video --seed N` deals them):
1. `train` (the defaults) on the fold's training videos: the deployed model;
2. `predict --keep-events` over the first half (by frames) of each test video with no offer: every
   `handover_start` there is a false start, whose clip (3 s before to 2 s after) a person marks not an offer
   (`label --ranges VIDEO:0-END=0`);
3. `train` again on the training videos and those clips (`--hard-negative-weight W`, each W given);
4. both models judged on streams the loop never saw: each test negative video's second half spliced before a test
   positive video (as many streams as the larger of the two; a video appears in more than one where the other
   kind is more numerous), classified as `predict` does.

Figures are pooled over folds and seeds with 95 % intervals by bootstrap over recordings (`event_scores`): false
alarms per minute of the second halves, fresh onset (offers the decision was off for) and misses on the positives.
Each retrained model's change from the deployed one is stated paired (`paired_changes`: every draw of recordings
judges both): the ratio of false alarms (after / before) and the difference of fresh onset (after - before).
Video 13 (an offer, then none: the only mixed video) is left out of the deployment and of the streams. Prints
markdown tables on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch

from handover_cli import api
from handover_cli.io.store import atomic_write_json
from handover_cli.labels.book import open_store
from handover_cli.learning.methods import load_predictor
from handover_cli.learning.splits import video_splits
from handover_cli.learning.stream_scores import RESAMPLES, Change, event_scores, paired_changes
from handover_cli.learning.streams import splice, stream_outcome, video_kind
from handover_cli.learning.timeline import DEFAULT_FRAME_RATE, fill_times
from handover_cli.schemas import EventScores, FeatureStore, FrameRecord, StreamOutcome
from handover_cli.stages.evaluate_streams import classify_stream

STORES = [Path("datasets/kwan2020/post_processing.json"), Path("../shared/datasets/kwan2020/post_processing.json")]


def write(store: FeatureStore, records: list[FrameRecord], path: Path) -> Path:
    atomic_write_json(path, FeatureStore(meta=store.meta, frames=records))
    return path


def by_video(records: list[FrameRecord]) -> dict[str, list[FrameRecord]]:
    videos: dict[str, list[FrameRecord]] = defaultdict(list)
    for record in records:
        videos[record.video_name].append(record)
    return {name: sorted(frames, key=lambda r: r.frame) for name, frames in videos.items()}


def keep_false_starts(store: FeatureStore, model: Path, halves: dict[str, list[FrameRecord]], folder: Path) -> list:
    """The deployed model over the first halves; each clip it keeps labelled 0, as a person would mark it."""
    first = write(store, [r for frames in halves.values() for r in frames], folder / "first_halves.json")
    api.predict(first, api.PredictConfig(model=model, keep_events=folder / "clips", features=False), progress=False)
    clips = sorted((folder / "clips").glob("*.json"))
    for clip in clips:
        video = FeatureStore.model_validate_json(clip.read_text()).meta.clip.video_name
        api.label(clip, api.LabelOptions(ranges=[f"{video}:0-10000000=0"]), progress=False)
    return clips


def judge(model: Path, seconds: dict[str, list[FrameRecord]], positives: dict[str, list[FrameRecord]], split: int):
    """Each second half spliced before a positive video, classified and judged."""
    predictor = load_predictor(model)
    negatives, offers = sorted(seconds), sorted(positives)
    outcomes: list[StreamOutcome] = []
    for index in range(max(len(negatives), len(offers))):
        parts = [seconds[negatives[index % len(negatives)]], positives[offers[index % len(offers)]]]
        names = [f"{negatives[index % len(negatives)]} (second half)", offers[index % len(offers)]]
        records = splice(parts, f"split{split}-stream{index}")
        sources = [name for name, part in zip(names, parts, strict=True) for _ in part]
        trace = classify_stream(predictor, records, sources)
        outcomes.append(
            stream_outcome(trace.name, split, sources, trace.times, trace.labels, trace.decisions, trace.starts)
        )
    return outcomes


def fold(store, records, split, seed, weights, folder: Path) -> tuple[dict[str, list[StreamOutcome]], int]:
    test = set(split.test)
    videos = by_video([r for r in records if r.key in test])
    kinds = {name: video_kind([r.label for r in frames]) for name, frames in videos.items()}
    negatives = {name: frames for name, frames in videos.items() if kinds[name] == "negative"}
    positives = {name: frames for name, frames in videos.items() if kinds[name] == "positive"}
    firsts = {name: frames[: len(frames) // 2] for name, frames in negatives.items()}
    seconds = {name: frames[len(frames) // 2 :] for name, frames in negatives.items()}
    base = write(store, [r for r in records if r.key not in test], folder / "train.json")
    before = folder / "before"
    api.train(base, before, api.TrainConfig(seed=seed), progress=False)
    clips = keep_false_starts(store, before, firsts, folder)
    outcomes = {"before": judge(before, seconds, positives, split.index)}
    for weight in weights:
        after = folder / f"after-{weight:g}"
        api.train([base, *clips], after, api.TrainConfig(seed=seed, hard_negative_weight=weight), progress=False)
        outcomes[f"after, weight {weight:g}"] = judge(after, seconds, positives, split.index)
    return outcomes, len(clips)


def interval(scores: EventScores, name: str, form: str) -> str:
    value = getattr(scores, name)
    if value is None:
        return "-"
    low, high = scores.intervals.get(name, [value, value])
    return f"{value:{form}} [{low:{form}}, {high:{form}}]"


def change(found: Change) -> str:
    """A paired change with its interval and the draws it rests on (those in which it was defined)."""
    if found.value is None:
        return "-"
    low, high = found.interval or [found.value, found.value]
    form = "+.2f" if found.kind == "difference" else ".2f"
    return f"{found.value:{form}} [{low:{form}}, {high:{form}}] ({found.resamples} draws)"


def table(pooled: dict[str, list[StreamOutcome]]) -> None:
    print("| model | false alarms / min (second halves) | fresh onset s | misses | precision | recall | score |")
    print("|---|---|---|---|---|---|---|")
    for name, outcomes in pooled.items():
        scores = event_scores(outcomes, resamples=RESAMPLES)
        print(
            f"| {name} | {interval(scores, 'false_alarms_per_minute', '.2f')} | "
            f"{interval(scores, 'fresh_onset_median_s', '.2f')} | {interval(scores, 'miss_rate', '.2f')} | "
            f"{interval(scores, 'precision', '.2f')} | {interval(scores, 'recall', '.2f')} | "
            f"{interval(scores, 'score', '.2f')} |"
        )
    scores = event_scores(pooled["before"])
    print(
        f"\n{scores.offers} offers of {scores.offer_recordings} positive videos; "
        f"{scores.distinct_negative_minutes:.2f} distinct negative minutes; {scores.recordings} recordings\n"
    )
    print("| change from before (paired) | false alarms, after / before | fresh onset, after - before (s) |")
    print("|---|---|---|")
    for name, outcomes in pooled.items():
        if name != "before":
            changes = paired_changes(pooled["before"], outcomes, resamples=RESAMPLES)
            fresh = changes["fresh_onset_median_s"]
            print(f"| {name} | {change(changes['false_alarms_per_minute'])} | {change(fresh)} |", flush=True)


def run(args, pooled: dict[str, list[StreamOutcome]]) -> int:
    store = open_store(args.store)
    records = [r for r in store.frames if r.ok and r.label is not None]
    fill_times(records, DEFAULT_FRAME_RATE)
    kept = 0
    with tempfile.TemporaryDirectory(prefix="false-starts-") as scratch:
        for seed in args.seeds:
            for split in video_splits(records, args.splits, seed):
                if args.folds is not None and split.index not in args.folds:
                    continue
                folder = Path(scratch) / f"seed{seed}-fold{split.index}"
                folder.mkdir()
                outcomes, clips = fold(store, records, split, seed, args.weight, folder)
                kept += clips
                for name, found in outcomes.items():
                    pooled[name] += found
                print(f"seed {seed} fold {split.index}: {clips} clips kept", file=sys.stderr, flush=True)
                if args.save is not None:
                    plain = {name: [o.model_dump(mode="json") for o in found] for name, found in pooled.items()}
                    args.save.write_text(json.dumps({"clips": kept, "outcomes": plain}), encoding="utf-8")
    return kept


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=next((p for p in STORES if p.exists()), STORES[-1]))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--splits", type=int, default=5)
    parser.add_argument("--folds", type=int, nargs="+", default=None)
    parser.add_argument("--weight", type=float, nargs="+", default=[2.0])
    parser.add_argument("--save", type=Path, default=None)
    parser.add_argument("--pool", type=Path, nargs="+", default=None)
    args = parser.parse_args()
    pooled: dict[str, list[StreamOutcome]] = defaultdict(list)
    start = time.perf_counter()
    if args.pool is not None:
        kept = 0
        for path in args.pool:
            saved = json.loads(path.read_text(encoding="utf-8"))
            kept += saved["clips"]
            for name, found in saved["outcomes"].items():
                pooled[name] += [StreamOutcome.model_validate(o) for o in found]
    elif not args.store.exists():
        sys.exit(f"{args.store}: not found; run `handover datasets fetch kwan2020`")
    else:
        kept = run(args, pooled)
    print(f"kwan2020: {kept} false-start clips kept and labelled 0; {time.perf_counter() - start:.0f} s; "
          f"CPU {torch.backends.cpu.get_cpu_capability()}\n")  # fmt: skip
    table(pooled)


if __name__ == "__main__":
    main()
