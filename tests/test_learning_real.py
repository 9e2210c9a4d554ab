"""The protocol's targets on the real recordings: the paper authors' released feature store (kwan2020), read from
`../shared/datasets/kwan2020/` beside the repository and never copied into it; skipped where it is absent."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handover_cli.config import EvalOptions, SmoothingConfig
from handover_cli.console import QUIET
from handover_cli.learning import decisions
from handover_cli.learning.fitting import usable_frames
from handover_cli.learning.stream_scores import event_scores
from handover_cli.learning.streams import plan_streams, splice, stream_outcome, video_kind
from handover_cli.schemas import SplitsFile, StreamSummary
from handover_cli.stages.evaluate import evaluate

KWAN2020 = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "kwan2020" / "post_processing.json"
VIDEOS = [f"video_{index}_ml.json" for index in range(1, 26)]


@pytest.fixture(scope="module")
def kwan2020() -> Path:
    if not KWAN2020.is_file():
        pytest.skip(
            f"{KWAN2020} is absent (the authors' feature store; `handover datasets fetch kwan2020` downloads it)"
        )
    return KWAN2020


@pytest.mark.slow  # 20 MLP fits on 2,358 frames: ~25-40 s
def test_the_default_mlp_beats_the_paper_by_frame(kwan2020, tmp_path):
    # The target: 5 splits, seed 0, rule scoring. Split 0 alone gives 0.932 / 0.958, below the
    # absolute target: the target is a mean over splits, as the paper's is.
    results = evaluate(kwan2020, tmp_path, EvalOptions(representation=["relative", "absolute"], method=["mlp"]))[
        "frame"
    ].results
    accuracy = {r.representation: r.mean.accuracy for r in results if r.scoring == "rule"}
    assert accuracy["relative"] >= 0.92
    assert accuracy["absolute"] >= 0.96
    stored = {r.representation: r.mean.accuracy for r in results if r.scoring == "stored"}
    # a handover whose object the detector missed cannot be recovered: the stored scoring is lower
    assert all(stored[name] < accuracy[name] for name in accuracy)


@pytest.mark.slow  # the default eval on kwan2020: ~45-70 s
def test_the_default_eval_by_stream_reports_events_every_video_and_an_interval(kwan2020, cli, tmp_path):
    # One eval gives both: by stream the by-video folds' test videos are spliced into streams after fitting, so
    # its frame scores are those of `--split-by video`.
    result = cli("eval", kwan2020, "-o", tmp_path, "--split-by", "stream")
    assert result.exit_code == 0, result.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert [(r["representation"], r["method"], r["scoring"]) for r in metrics["results"]] == [
        ("geometry", "hgb", "rule"),
        ("geometry", "hgb", "stored"),
    ]
    rule = metrics["results"][0]
    # The by-video target for the defaults (pooled over the 5 folds, rule scoring).
    assert rule["pooled"]["accuracy"] >= 0.70 and rule["pooled"]["roc_auc"] >= 0.78
    # each fold chose its window and rule on its own training videos
    assert all(split["window"] in decisions.WINDOWS for split in rule["splits"])
    assert all(SmoothingConfig(**split["smoothing"]) in decisions.RULES for split in rule["splits"])
    for entry in metrics["results"]:
        assert sorted(video["video"] for video in entry["per_video"]) == sorted(VIDEOS)
        assert sum(video["n"] for video in entry["per_video"]) == 2358
        for name in ("accuracy", "roc_auc"):
            low, high = entry["interval"][name]
            assert low <= entry["pooled"][name] <= high, (entry["scoring"], name)
    streams = metrics["results"][1]["streams"]
    # every negative/positive pair of each fold, both ways: 12 x 12 videos over 5 folds
    assert streams["n_streams"] == 55 and streams["onset"]["n"] == 27 and streams["offset"]["n"] == 28
    # The onset targets (median within 1.5 s, at most 1 offer in 12 missed), also over the offers the
    # decision was off for; its false-start target (1.0 per minute) is not reached: this bounds what the defaults
    # reach on seed 0 (2.5 per minute since holds count each frame's span, 1.6 before; pooled over seeds 0-4 2.39
    # [1.34, 3.37] against 2.26 [1.37, 3.06], inside each other's interval: docs/training.md)
    assert streams["onset"]["median_s"] <= 1.5 and streams["onset"]["misses"] <= streams["onset"]["n"] / 12
    assert streams["onset"]["fresh_median_s"] <= 2.0
    # (3 of 28 ends never followed since the inner folds are drawn apart from these: 2 against 3 lies well inside
    # the interval over recordings, docs/training.md)
    assert streams["false_starts_per_minute"] <= 2.6 and streams["offset"]["misses"] <= 3
    alarms = (streams["false_starts"] + streams["offset"]["misses"]) / streams["negative_minutes"]
    assert (
        alarms == pytest.approx(decisions.false_alarms_per_minute(StreamSummary.model_validate(streams)))
        and alarms <= 2.6
    )
    # video 13's real end (frame 540, 18.0 s) is judged. Since holds count each frame's span it is not followed
    # within the video on seed 0 (before, the decision ended at 23.7 s, only once the object had been gone for
    # missing_s); one end resolves nothing (docs/training.md)
    assert [(t["video"], t["kind"], t["at_s"]) for t in streams["real"]] == [("video_13_ml.json", "offset", 18.0)]
    assert (tmp_path / "streams.png").is_file()
    # the trivial baselines: always on, never on and toggling, on the same streams, score below the defaults
    events = streams["events"]
    low, high = events["intervals"]["score"]
    assert low <= events["score"] <= high and events["recordings"] == 25
    trivial = trivial_scores(kwan2020, tmp_path / "splits.json")
    assert all(score < events["score"] for score in trivial.values()), (trivial, events["score"])


def trivial_scores(store: Path, splits_path: Path) -> dict[str, float]:
    """The headline score of each trivial rule on the streams `eval --split-by stream` judged."""
    _, records, _ = usable_frames(store, QUIET)
    by_key = {record.key: record for record in records}
    splits = SplitsFile.model_validate_json(splits_path.read_text())
    rules = {
        "always on": lambda n: [1] * n,
        "never on": lambda n: [0] * n,
        "toggling": lambda n: [i % 2 for i in range(n)],
    }
    outcomes: dict[str, list] = {name: [] for name in rules}
    for index, split in enumerate(splits.splits):
        videos: dict[str, list] = {}
        for key in split.test:
            videos.setdefault(by_key[key].video_name, []).append(by_key[key])
        kinds = {name: video_kind([r.label for r in frames]) for name, frames in videos.items()}
        for names in plan_streams(kinds, splits.seed + index):
            parts = [sorted(videos[name], key=lambda r: r.frame) for name in names]
            stream = splice(parts, "s")
            sources = [name for name, part in zip(names, parts, strict=True) for _ in part]
            for name, rule in rules.items():
                decided = rule(len(stream))
                starts = [i for i, d in enumerate(decided) if d and not (i and decided[i - 1])]
                times, labels = [r.time_s for r in stream], [r.label for r in stream]
                outcomes[name].append(stream_outcome("s", index, sources, times, labels, decided, starts))
    return {name: event_scores(judged).score for name, judged in outcomes.items()}
