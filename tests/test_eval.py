from __future__ import annotations

import json
from collections import Counter

import pytest
from helpers import Cli
from hypothesis import given, settings
from hypothesis import strategies as st

from handover_cli.config import EvalOptions
from handover_cli.console import QUIET
from handover_cli.dev.synthetic import legacy_items, synthetic_store, write_store
from handover_cli.errors import InputError
from handover_cli.learning.metrics import metric_values, summarise
from handover_cli.learning.splits import make_splits
from handover_cli.schemas import FrameRecord, SplitMetrics
from handover_cli.stages.evaluate import evaluate

FAST = ["--method", "mlp", "--epochs", "40", "--hidden", "32", "--splits", "3"]
METRIC_KEYS = {"accuracy", "precision", "recall", "f1", "roc_auc"}


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    return write_store(synthetic_store(8, 30, seed=0), tmp_path_factory.mktemp("store") / "feats.json")


@pytest.fixture(scope="module")
def both(store_path, tmp_path_factory):
    """One `eval --split-by both` over two representations, shared by the tests that read its outputs."""
    out = tmp_path_factory.mktemp("runs") / "both"
    args = ["eval", str(store_path), "-o", str(out), "--split-by", "both", "-r", "relative,normalised", *FAST]
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("COLUMNS", "200")  # tables unwrapped, for the assertions on their text
        result = Cli()(*args)
    assert result.exit_code == 0, result.stderr
    return out, result


def records(labels_by_video: dict[str, list[int]]) -> list[FrameRecord]:
    return [
        FrameRecord(video_name=video, frame=index, label=label)
        for video, labels in labels_by_video.items()
        for index, label in enumerate(labels)
    ]


def test_eval_writes_metrics_shaped_as_specified(both):
    out, _ = both
    for protocol in ("frame", "video"):
        folder = out / protocol
        assert sorted(p.name for p in folder.iterdir()) == ["confusion.png", "metrics.json", "roc.png", "splits.json"]
        metrics = json.loads((folder / "metrics.json").read_text())
        assert {"schema_version", "split_by", "n_splits", "seed", "results"} <= set(metrics)
        assert (metrics["split_by"], metrics["n_splits"], metrics["seed"]) == (protocol, 3, 0)
        assert [(r["representation"], r["method"], r["scoring"]) for r in metrics["results"]] == [
            ("relative", "mlp", "rule"),
            ("relative", "mlp", "stored"),
            ("normalised", "mlp", "rule"),
            ("normalised", "mlp", "stored"),
        ]
        for result in metrics["results"]:
            assert set(result["mean"]) == METRIC_KEYS and set(result["std"]) == METRIC_KEYS
            assert len(result["splits"]) == 3
            for split in result["splits"]:
                assert METRIC_KEYS | {"n_train", "n_test", "confusion", "window", "smoothing"} == set(split)
                assert split["n_train"] + split["n_test"] <= 237


def test_eval_learns_the_rule_well_above_chance(both):
    out, _ = both
    for protocol in ("frame", "video"):
        for result in json.loads((out / protocol / "metrics.json").read_text())["results"]:
            # new people and rooms (by video) are harder than unseen frames of known videos (by frame)
            assert result["mean"]["roc_auc"] > (0.85 if protocol == "frame" else 0.7), (
                protocol,
                result["representation"],
            )
            if protocol == "frame":  # balanced test sets: chance is 0.5
                assert result["mean"]["accuracy"] > 0.75, result["representation"]


def test_eval_prints_the_table_and_the_protocol_contrast(both):
    _, result = both
    text = result.stderr
    assert "by frame: mean ± std over 3 splits" in text
    assert "by video: mean ± std over 3 splits" in text
    assert "by frame against by video (people and rooms never seen in training), rule scoring" in text
    assert "accuracy (rule)" in text and "accuracy (stored)" in text
    assert "Σ tn fp / fn tp" in text
    assert "AUC gap" in text


def test_video_splits_hold_out_whole_videos(both, store_path):
    out, _ = both
    splits = json.loads((out / "video" / "splits.json").read_text())
    videos = {record.video_name for record in synthetic_store(8, 30, seed=0).frames}
    tested = Counter()
    for split in splits["splits"]:
        train = {key.split("/")[0] for key in split["train"]}
        test = {key.split("/")[0] for key in split["test"]}
        assert not train & test
        tested.update(test)
    assert set(tested) == videos and set(tested.values()) == {1}


def test_frame_split_test_sets_are_class_balanced(both, store_path):
    out, _ = both
    labels = {record.key: record.label for record in synthetic_store(8, 30, seed=0).frames}
    splits = json.loads((out / "frame" / "splits.json").read_text())
    assert splits["test_fraction"] == 0.2
    for split in splits["splits"]:
        counts = Counter(labels[key] for key in split["test"])
        assert counts[0] == counts[1] > 0
        assert not set(split["train"]) & set(split["test"])


def test_reused_splits_file_gives_the_same_numbers(both, store_path, tmp_path, cli):
    out, _ = both
    result = cli(
        "eval", store_path, "-o", tmp_path / "again", "-r", "relative", "--splits-file", out / "video" / "splits.json",
        *FAST,
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    again = json.loads((tmp_path / "again" / "metrics.json").read_text())["results"][0]
    first = json.loads((out / "video" / "metrics.json").read_text())["results"][0]
    assert again["splits"] == first["splits"] and again["mean"] == first["mean"]


def test_a_splits_file_is_checked_before_the_store_is_read(cli, tmp_path):
    """As every option is: the store's notice (frames left out) never comes before the splits file's error."""
    store = write_store(synthetic_store(4, 10, seed=0, p_bad=0.3), tmp_path / "feats.json")
    frame_splits = tmp_path / "splits.json"
    frame_splits.write_text(make_splits(records({"v": [0, 1, 0, 1]}), "frame", 1, 0).model_dump_json())
    folder = tmp_path / "folder"
    folder.mkdir()
    for args, line in [
        (["--splits-file", folder], f"error: {folder}: is a folder, expected a splits file (JSON); give the "
         "splits.json that `handover eval` wrote"),
        (["--splits-file", frame_splits, "--split-by", "video"], f"error: --split-by video but {frame_splits} "
         "holds frame splits; drop one of them"),
    ]:  # fmt: skip
        result = cli("eval", store, "-o", tmp_path / "run", *args)
        assert (result.exit_code, result.stderr) == (1, line + "\n")


def test_splits_file_naming_frames_the_store_lacks(store_path, tmp_path):
    splits = make_splits(records({"elsewhere": [0, 1, 0, 1]}), "frame", 1, 0)
    path = tmp_path / "splits.json"
    path.write_text(splits.model_dump_json())
    with pytest.raises(InputError) as err:
        evaluate(store_path, tmp_path / "run", EvalOptions(splits_file=path))
    assert str(err.value) == (
        f"{path}: split 0 names frame 'elsewhere/{splits.splits[0].train[0].split('/')[1]}', which {store_path} "
        "does not hold as a usable (status ok, labelled) frame; make new splits by leaving out --splits-file"
    )


def test_same_seed_same_metrics(store_path, tmp_path):
    options, overrides = EvalOptions(split_by="video", splits=2, seed=7), {"epochs": 5, "hidden": [8]}
    first = evaluate(store_path, tmp_path / "a", options, overrides=overrides)["video"]
    second = evaluate(store_path, tmp_path / "b", options, overrides=overrides)["video"]
    assert first.results == second.results


def test_legacy_layout_through_eval(cli, tmp_path):
    legacy = tmp_path / "legacy.json"
    legacy.write_text(json.dumps(legacy_items(synthetic_store(4, 20, seed=2))))
    result = cli("eval", legacy, "-o", tmp_path / "run", "--split-by", "video", "-r", "absolute-kwan2020", *FAST)
    assert result.exit_code == 0, result.stderr
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["results"][0]["representation"] == "absolute-kwan2020"


def test_fewer_videos_than_folds_is_one_clear_line(cli, tmp_path):
    store = write_store(synthetic_store(3, 10), tmp_path / "feats.json")
    result = cli("eval", store, "-o", tmp_path / "run", "--split-by", "video", "--splits", "5")
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines()[-1] == (
        "error: 3 videos but --splits 5 holds out whole videos: need at least 5 videos; "
        "use fewer splits or --split-by frame"
    )


def test_an_unknown_preset_is_named_as_train_names_it(cli, tmp_path):
    store = write_store(synthetic_store(2, 10), tmp_path / "feats.json")
    result = cli("eval", store, "-o", tmp_path / "run", "--preset", "fast")
    assert (result.exit_code, result.stderr) == (1, "error: unknown preset 'fast'; choose from default, paper\n")
    with pytest.raises(InputError) as err:
        evaluate(store, tmp_path / "run", EvalOptions(preset="fast"))
    assert str(err.value) == "unknown preset 'fast'; choose from default, paper"
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("splits,videos", [("1", 4), ("loo", 1)])
def test_one_fold_by_video_is_one_clear_line(cli, tmp_path, splits, videos):
    """One fold by video tests every video and leaves nothing to train on: said as such, not as a fit that found
    one class."""
    store = write_store(synthetic_store(videos, 10), tmp_path / "feats.json")
    result = cli("eval", store, "-o", tmp_path / "run", "--split-by", "video", "--splits", splits)
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines()[-1] == (
        f"error: {'1 video' if videos == 1 else '4 videos'} in 1 fold by video: that fold tests every video and "
        "trains on none; give --splits 2 or more (and a store of 2 or more videos), or --split-by frame"
    )
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "args,message",
    [
        (["-r", "relative,pixels"], "error: unknown representation 'pixels'; choose from geometry, invariant, "
         "relative, absolute, relative-kwan2020, absolute-kwan2020, normalised, all"),
        (["--split-by", "room"], "error: --split-by 'room': must be 'frame', 'video', 'paper', 'both' or 'stream'"),
        (["--splits", "0"], "error: --splits 0: must be at least 1"),
    ],
)  # fmt: skip
def test_bad_options_are_one_clear_line(cli, store_path, tmp_path, args, message):
    result = cli("eval", store_path, "-o", tmp_path / "run", *args)
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines()[-1] == message


@pytest.mark.parametrize("command", ["eval", "train"])
def test_a_missing_store_is_one_line_saying_how_to_make_one(cli, tmp_path, command):
    result = cli(command, tmp_path / "nope.json", "-o", tmp_path / "run")
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines() == [
        f"error: {tmp_path / 'nope.json'}: no such feature store; write one with `handover extract FRAMES -o FILE`"
    ]


def test_unlabelled_store_is_refused_by_eval(cli, tmp_path):
    store = write_store(synthetic_store(2, 5, labelled=False), tmp_path / "feats.json")
    result = cli("eval", store, "-o", tmp_path / "run")
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines()[-1] == (
        f"error: {store}: no frame is labelled; label frames with `handover label {store}` first"
    )


labels_by_video = st.dictionaries(
    st.text(alphabet="abcdefgh", min_size=1, max_size=3),
    st.lists(st.integers(0, 1), min_size=1, max_size=6),
    min_size=1,
    max_size=12,
)


@settings(max_examples=60, deadline=None)
@given(labels_by_video, st.integers(2, 5), st.integers(0, 2**16))
def test_no_video_is_ever_on_both_sides_of_a_video_split(videos, n_splits, seed):
    frames = records(videos)
    if len(videos) < n_splits:
        with pytest.raises(InputError, match="need at least"):
            make_splits(frames, "video", n_splits, seed)
        return
    splits = make_splits(frames, "video", n_splits, seed)
    assert len(splits.splits) == n_splits
    tested = Counter()
    for split in splits.splits:
        train_videos = {key.rsplit("/", 1)[0] for key in split.train}
        test_videos = {key.rsplit("/", 1)[0] for key in split.test}
        assert not train_videos & test_videos
        assert sorted(split.train + split.test) == sorted(record.key for record in frames)
        tested.update(test_videos)
    assert set(tested) == set(videos) and set(tested.values()) == {1}


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, 1), min_size=4, max_size=80), st.integers(0, 2**16))
def test_every_frame_split_test_set_is_balanced(labels, seed):
    frames = records({"v": labels})
    if min(labels.count(0), labels.count(1)) < 2:
        with pytest.raises(InputError, match="too few frames for a class-balanced test set"):
            make_splits(frames, "frame", 3, seed)
        return
    for split in make_splits(frames, "frame", 3, seed).splits:
        by_key = {record.key: record.label for record in frames}
        counts = Counter(by_key[key] for key in split.test)
        assert counts[0] == counts[1] >= 1
        assert sorted(split.train + split.test) == sorted(by_key)


def test_metric_values_and_summary():
    values = metric_values([0, 0, 1, 1], [0.1, 0.6, 0.7, 0.4])
    assert values == {
        "accuracy": 0.5,
        "precision": 0.5,
        "recall": 0.5,
        "f1": 0.5,
        "roc_auc": 0.75,
        "confusion": [[1, 1], [1, 1]],
        "n_test": 4,
    }
    assert metric_values([1, 1], [0.9, 0.2])["roc_auc"] is None
    splits = [SplitMetrics(**values, n_train=10), SplitMetrics(**{**values, "accuracy": 1.0}, n_train=10)]
    mean, std = summarise(splits)
    assert mean.accuracy == 0.75 and std.accuracy == pytest.approx(0.35355339)
    assert summarise(splits[:1])[1].accuracy == 0.0


def test_method_all_covers_every_registered_feature_method(store_path, tmp_path):
    from handover_cli.learning.methods import IMAGE_METHODS, METHODS

    options = EvalOptions(method=["mlp"], representation=["all"], split_by="frame", splits=1)
    overrides = {"epochs": 2, "hidden": [4]}
    results = evaluate(store_path, tmp_path / "run", options, overrides=overrides, reporter=QUIET)["frame"].results
    assert [r.representation for r in results if r.scoring == "rule"] == [
        "geometry",
        "invariant",
        "relative",
        "absolute",
        "relative-kwan2020",
        "absolute-kwan2020",
        "normalised",
    ]
    assert "mlp" in METHODS and "mlp" not in IMAGE_METHODS


QUICK = ["--method", "logreg", "--splits", "2", "--window", "1", "--smoothing", "none"]


def test_eval_refuses_an_output_folder_holding_a_model(cli, store_path, tmp_path):
    run = tmp_path / "run"
    assert (
        cli("train", store_path, "-o", run, "--method", "logreg", "--window", "1", "--smoothing", "none").exit_code == 0
    )
    trained = (run / "metrics.json").read_text()
    result = cli("eval", store_path, "-o", run, *QUICK)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {run}: holds `handover train`'s model.pt; give eval another -o folder\n",
    )
    assert (run / "metrics.json").read_text() == trained


def test_eval_by_stream_never_reads_its_output_folder_as_a_model(cli, store_path, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "config.json").write_text("{")  # not a run config: eval's folds are no run folder's
    result = cli("eval", store_path, "-o", out, "--split-by", "stream", *QUICK)
    assert result.exit_code == 0, result.stderr
    assert json.loads((out / "metrics.json").read_text())["kind"] == "metrics"
