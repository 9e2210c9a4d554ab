from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError
from rich.console import Console

from handover_cli import __version__
from handover_cli.config import HARD_NEGATIVE_WEIGHT, MAX_HARD_NEGATIVE_WEIGHT
from handover_cli.console import QUIET, Reporter
from handover_cli.dev.synthetic import legacy_items, synthetic_store, write_store
from handover_cli.errors import InputError
from handover_cli.learning import mlp
from handover_cli.learning.detections import has_object
from handover_cli.learning.features import feature_matrix
from handover_cli.learning.fitting import training_frames
from handover_cli.learning.inputs import classifier_inputs
from handover_cli.learning.methods import LOADERS, METHODS, load_predictor
from handover_cli.learning.metrics import score
from handover_cli.learning.mlp import fit_mlp, validation_part
from handover_cli.learning.option_values import make_config, parse_hidden
from handover_cli.schemas import (
    CHECKPOINT_FORMAT,
    ClipSource,
    FeatureStore,
    StoreMeta,
    TrainConfig,
    load_feature_store,
)
from handover_cli.stages import train as train_stage
from handover_cli.stages.train import train

FAST = ["--method", "mlp", "--epochs", "40", "--hidden", "32,16", "--val-fraction", "0.15", "--patience", "20"]


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    return write_store(synthetic_store(8, 30, seed=0), tmp_path_factory.mktemp("store") / "feats.json")


@pytest.fixture(scope="module")
def unseen():
    """Frames of other people in other rooms."""
    return [record for record in synthetic_store(6, 30, seed=1).frames if record.ok]


@pytest.fixture(scope="module")
def run_dir(store_path, tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "mlp"
    config = make_config(representation="normalised", epochs=60, hidden=[32, 16], method="mlp")
    train(store_path, run, config, QUIET)
    return run


def records_of(path):
    return [record for record in FeatureStore.model_validate_json(path.read_text()).frames if record.ok]


def test_train_writes_the_run_folder(cli, store_path, tmp_path):
    result = cli("train", store_path, "-o", tmp_path / "run", "--representation", "absolute", *FAST)
    assert result.exit_code == 0, result.stderr
    assert sorted(path.name for path in (tmp_path / "run").iterdir()) == [
        "config.json",
        "curves.png",
        "metrics.json",
        "model.pt",
    ]
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["kind"] == "run_config" and config["train"]["representation"] == "absolute"
    assert config["train"]["hidden"] == [32, 16] and config["train"]["epochs"] == 40
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["kind"] == "train_metrics" and metrics["n_excluded"] == 3
    assert metrics["training"]["n_test"] + metrics["validation"]["n_test"] == 237
    assert "3 of 240 frames left out (3 with status not ok, 0 unlabelled)" in " ".join(result.stderr.split())


def test_checkpoint_loads_with_weights_only_and_holds_what_predict_needs(run_dir):
    checkpoint = torch.load(run_dir / "model.pt", weights_only=True)
    assert checkpoint["method"] == "mlp"
    assert checkpoint["representation"] == "normalised"
    assert checkpoint["model_args"]["hidden"] == [32, 16]
    assert checkpoint["threshold"] == 0.5
    assert checkpoint["label_rule"] == {"positive": "handover", "no_object_rule": True}
    assert len(checkpoint["feature_names"]) == len(checkpoint["normalisation"]["mean"])
    assert TrainConfig.model_validate(checkpoint["config"]).representation == "normalised"


def test_round_trip_through_load_predictor_gives_the_same_probabilities(store_path, unseen, tmp_path):
    fitted = fit_mlp(
        records_of(store_path),
        make_config(representation="relative", epochs=10, method="mlp"),
        store_path.parent,
        QUIET,
    )
    fitted.save(tmp_path)
    loaded = load_predictor(tmp_path)
    assert loaded.config == fitted.config
    np.testing.assert_array_equal(loaded.predict_proba(unseen), fitted.predict_proba(unseen))


def test_learns_the_rule_well_above_chance_on_unseen_videos(run_dir, unseen):
    values = score(load_predictor(run_dir), unseen)
    assert values["accuracy"] > 0.8
    assert values["roc_auc"] > 0.9


def test_no_object_frames_get_probability_zero(run_dir, unseen):
    predictor = load_predictor(run_dir)
    probabilities = predictor.predict_proba(unseen)
    without = np.asarray([not has_object(record) for record in unseen])
    assert without.any()
    assert (probabilities[without] == 0).all()
    assert (probabilities[~without] > 0).all()


def test_same_seed_same_numbers_other_seed_other_numbers(store_path, unseen):
    records = records_of(store_path)
    config = make_config(epochs=15, hidden=[16], seed=3, method="mlp")
    first = fit_mlp(records, config, store_path.parent, QUIET)
    second = fit_mlp(records, config, store_path.parent, QUIET)
    assert first.history.train_loss == second.history.train_loss
    np.testing.assert_array_equal(first.predict_proba(unseen), second.predict_proba(unseen))
    other = fit_mlp(records, config.model_copy(update={"seed": 4}), store_path.parent, QUIET)
    assert not np.array_equal(first.predict_proba(unseen), other.predict_proba(unseen))


def test_results_do_not_depend_on_the_callers_thread_count(store_path, unseen):
    records = records_of(store_path)
    config = make_config(epochs=5, hidden=[16], method="mlp")
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        two = fit_mlp(records, config, store_path.parent, QUIET).predict_proba(unseen)
        torch.set_num_threads(1)
        one = fit_mlp(records, config, store_path.parent, QUIET).predict_proba(unseen)
    finally:
        torch.set_num_threads(previous)
    np.testing.assert_array_equal(one, two)


@pytest.mark.parametrize("method", ["hgb", "mlp"])
def test_a_fit_and_its_decision_do_not_depend_on_the_global_random_state(tmp_path, unseen, method):
    """Every draw of a fit (inner folds, streams, the model's own) takes the config's seed: reseeding Python's,
    numpy's and torch's global generators between two fits (as a test runner's plugin may) changes nothing."""
    records = [record for record in synthetic_store(6, 20, seed=0).frames if record.ok]
    config = make_config(method=method, epochs=5, hidden=[16])
    fits = []
    for seed in (1, 2):
        random.seed(seed)
        np.random.seed(seed)
        torch.manual_seed(seed)
        fits.append(METHODS[method](records, config, tmp_path, QUIET))
    first, second = fits
    assert first.decision == second.decision
    np.testing.assert_array_equal(first.predict_proba(unseen), second.predict_proba(unseen))


def test_legacy_layout_trains(cli, tmp_path):
    store = synthetic_store(4, 20, seed=2, p_bad=0.0)
    legacy = tmp_path / "legacy.json"
    legacy.write_text(json.dumps(legacy_items(store)))
    result = cli("train", legacy, "-o", tmp_path / "run", *FAST)
    assert result.exit_code == 0, result.stderr
    assert "legacy list layout (authors' release), normalised on load: 80 frames" in " ".join(result.stderr.split())
    assert load_predictor(tmp_path / "run").predict_proba(store.frames).shape == (80,)


def test_paper_preset_is_the_authors_recipe():
    relative = make_config("paper", "relative")
    assert relative.hidden == [512, 1024, 2048, 1024, 512]
    assert (relative.lr, relative.batch_size, relative.epochs, relative.standardize) == (1e-6, 64, 500, False)
    assert (relative.patience, relative.val_fraction, relative.weight_decay) == (0, 0.0, 0.0)
    assert make_config("paper", "absolute-kwan2020").epochs == 100
    assert make_config("paper", "absolute", epochs=3).epochs == 3


def test_paper_preset_trains_on_raw_inputs(store_path, unseen):
    config = make_config("paper", "absolute", epochs=1, hidden=[8])
    predictor = fit_mlp(records_of(store_path), config, store_path.parent, QUIET)
    assert predictor.standardiser is None and predictor.history.val_loss == []
    assert predictor.predict_proba(unseen).shape == (len(unseen),)


def write(tmp_path, store: FeatureStore, name="feats.json"):
    return write_store(store, tmp_path / name)


def one_class(store: FeatureStore) -> FeatureStore:
    for record in store.frames:
        record.label = 0
    return store


def other_version(tmp_path):
    path = write(tmp_path, synthetic_store(2, 5))
    data = json.loads(path.read_text())
    data["schema_version"] = 99
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    "make,args,message",
    [
        (
            lambda tmp: write(tmp, FeatureStore()),
            [],
            "error: {store}: the store holds no frames; run `handover extract` on some frames first",
        ),
        (
            lambda tmp: write(tmp, synthetic_store(2, 5, labelled=False)),
            [],
            "error: {store}: no frame is labelled; label frames with `handover label {store}` first",
        ),
        (
            lambda tmp: write(tmp, one_class(synthetic_store(2, 10, p_bad=0.0))),
            [],
            "error: {store}: all 20 labelled frames have label 0; label frames of both classes (1 = handover, 0 = not)",
        ),
        (
            other_version,
            [],
            "error: {store}: schema_version 99 is not supported by handover 0.1.0 (expects 1, 2 or 3); "
            "re-create the file with this version",
        ),
        (
            lambda tmp: write(tmp, synthetic_store(2, 10)),
            ["--representation", "pixels"],
            "error: unknown representation 'pixels'; choose from geometry, invariant, relative, absolute, "
            "relative-kwan2020, absolute-kwan2020, normalised, all",
        ),
        (
            lambda tmp: write(tmp, synthetic_store(2, 10)),
            ["--method", "svm"],
            f"error: unknown method 'svm'; choose from {', '.join(METHODS)}",
        ),
        (
            lambda tmp: write(tmp, synthetic_store(2, 10)),
            ["--hidden", "12,a"],
            "error: --hidden '12,a': give layer sizes as comma-separated positive integers, e.g. 128,64",
        ),
        (
            lambda tmp: write(tmp, synthetic_store(2, 10)),
            ["--preset", "fast"],
            "error: unknown preset 'fast'; choose from default, paper",
        ),
        (
            lambda tmp: write(tmp, synthetic_store(2, 10)),
            ["--lr", "0"],
            "error: --lr 0: must be positive",
        ),
        (
            lambda tmp: write(tmp, synthetic_store(2, 10)),
            ["--val-split-by", "person"],
            "error: --val-split-by 'person': must be 'frame' or 'video'",
        ),
    ],
)
def test_bad_inputs_are_one_clear_line(cli, tmp_path, make, args, message):
    store = make(tmp_path)
    result = cli("train", store, "-o", tmp_path / "run", *args)
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines()[-1] == message.format(store=store)


def test_load_predictor_explains_a_missing_or_damaged_run(tmp_path):
    with pytest.raises(InputError) as err:
        load_predictor(tmp_path / "nothing")
    path = tmp_path / "nothing" / "model.pt"
    assert str(err.value) == (
        f"{path}: no trained model here; train one with `handover train FEATS -o {tmp_path / 'nothing'}`"
    )
    (tmp_path / "model.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError) as err:
        load_predictor(tmp_path)
    assert str(err.value).startswith(f"{tmp_path / 'model.pt'}: not a readable checkpoint (")
    torch.save({"method": "knn"}, tmp_path / "model.pt")
    with pytest.raises(InputError) as err:
        load_predictor(tmp_path)
    assert str(err.value) == f"{tmp_path / 'model.pt'}: checkpoint of unknown method 'knn'; known: {', '.join(LOADERS)}"
    torch.save({"method": "mlp"}, tmp_path / "model.pt")
    with pytest.raises(InputError) as err:
        load_predictor(tmp_path)
    assert str(err.value) == (
        f"{tmp_path / 'model.pt'}: damaged mlp checkpoint (field 'format': Field required (+2 more)); train it again"
    )


def test_parse_hidden():
    assert parse_hidden("128, 64") == [128, 64]
    assert parse_hidden(None) is None


def test_validation_by_video_holds_out_whole_videos_of_both_classes():
    labels = np.array([0, 1] * 10, dtype=np.float32)
    groups = [f"v{i // 4}" for i in range(20)]  # five videos of four frames
    mask = validation_part(labels, 0.3, seed=2, groups=groups)
    held = {name for name, taken in zip(groups, mask, strict=True) if taken}
    assert held and all(mask[i] == (groups[i] in held) for i in range(20))
    assert mask.sum() >= 6 and set(labels[mask]) == set(labels[~mask]) == {0.0, 1.0}
    assert np.array_equal(mask, validation_part(labels, 0.3, seed=2, groups=groups))


def test_validation_by_video_is_empty_when_a_part_would_lack_a_class():
    labels = np.array([0, 0, 1, 1], dtype=np.float32)
    assert not validation_part(labels, 0.5, seed=0, groups=["a", "a", "b", "b"]).any()


def test_fit_with_validation_by_video_never_validates_on_a_training_video():
    records = [record for record in synthetic_store(12, 10, seed=0).frames if record.ok]
    config = make_config(epochs=5, hidden=[16], val_split_by="video", val_fraction=0.25, method="mlp")
    predictor = fit_mlp(records, config, Path("."), QUIET)
    held = {key.split("/")[0] for key in predictor.history.val_keys}
    trained = {record.video_name for record in records if record.key not in set(predictor.history.val_keys)}
    assert held and not held & trained


def test_with_fewer_than_ten_videos_validation_stays_by_frame(store_path):
    records = records_of(store_path)  # 8 videos
    config = make_config(epochs=5, hidden=[16], val_split_by="video", val_fraction=0.25, method="mlp")
    predictor = fit_mlp(records, config, store_path.parent, QUIET)
    held = {key.split("/")[0] for key in predictor.history.val_keys}
    trained = {record.video_name for record in records if record.key not in set(predictor.history.val_keys)}
    assert held & trained


def test_checkpoints_record_their_format_and_the_version_that_wrote_them(run_dir, tmp_path):
    checkpoint = torch.load(run_dir / "model.pt", weights_only=True)
    assert (checkpoint["format"], checkpoint["toolkit_version"]) == (CHECKPOINT_FORMAT, __version__)
    # One written before checkpoints recorded the version still loads.
    del checkpoint["toolkit_version"]
    torch.save(checkpoint, tmp_path / "model.pt")
    assert load_predictor(tmp_path).config.method == "mlp"


@pytest.mark.parametrize(
    "version,writer", [("9.0.0", "handover 9.0.0"), (None, "an unknown version")], ids=["recorded", "unrecorded"]
)
def test_a_checkpoint_of_another_format_says_which_version_wrote_it(run_dir, tmp_path, version, writer):
    checkpoint = torch.load(run_dir / "model.pt", weights_only=True)
    checkpoint.pop("toolkit_version")
    torch.save({**checkpoint, "format": 2, **({"toolkit_version": version} if version else {})}, tmp_path / "model.pt")
    with pytest.raises(InputError) as err:
        load_predictor(tmp_path)
    assert str(err.value) == (
        f"{tmp_path / 'model.pt'}: checkpoint format 2 was written by {writer}; handover {__version__} reads format 1: "
        "load it with the version that wrote it, or train the model again"
    )


def test_a_model_fitted_from_python_loads_back_deciding_the_same(tmp_path):
    """docs/training.md's "From Python": a fit from the registry with the default config chooses its window as
    `train` does, so `load_predictor` reads back what it saved."""
    frames = [record for record in synthetic_store(n_videos=8, frames_per_video=40, seed=0).frames if record.ok]
    predictor = METHODS["hgb"](frames, TrainConfig(), tmp_path, QUIET)
    assert predictor.config.window != "auto" and predictor.config.smoothing != "auto"
    predictor.save(tmp_path / "run")
    loaded = load_predictor(tmp_path / "run")
    assert loaded.config == predictor.config
    np.testing.assert_array_equal(loaded.predict_proba(frames), predictor.predict_proba(frames))


def test_a_checkpoint_from_before_decisions_still_loads_per_frame(tmp_path):
    frames = [record for record in synthetic_store(n_videos=4, frames_per_video=20, seed=0).frames if record.ok]
    predictor = METHODS["hgb"](frames, TrainConfig(window=1, smoothing=None), tmp_path, QUIET)
    predictor.save(tmp_path / "run")
    checkpoint = torch.load(tmp_path / "run" / "model.pt", weights_only=True)
    del checkpoint["config"]["window"], checkpoint["config"]["smoothing"]
    torch.save(checkpoint, tmp_path / "run" / "model.pt")
    loaded = load_predictor(tmp_path / "run")
    assert (loaded.config.window, loaded.config.smoothing) == (1, None)
    np.testing.assert_array_equal(loaded.predict_proba(frames), predictor.predict_proba(frames))


def test_train_refuses_an_output_folder_holding_eval_results(cli, store_path, tmp_path):
    quick = ["--method", "logreg", "--window", "1", "--smoothing", "none"]
    out = tmp_path / "out"
    assert cli("eval", store_path, "-o", out, "--splits", "2", *quick).exit_code == 0
    evaluated = (out / "metrics.json").read_text()
    result = cli("train", store_path, "-o", out, *quick)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {out}: holds `handover eval`'s splits.json; give train another -o folder\n",
    )
    assert (out / "metrics.json").read_text() == evaluated
    # a run folder of train's own is trained again
    assert cli("train", store_path, "-o", tmp_path / "run", *quick).exit_code == 0
    assert cli("train", store_path, "-o", tmp_path / "run", *quick).exit_code == 0


@pytest.mark.parametrize("command", ["train", "eval"])
def test_an_output_that_is_a_file_is_refused_before_the_store_is_read(cli, tmp_path, command):
    """Before: the store's notice (frames left out) came first, then this line."""
    store = write_store(synthetic_store(4, 10, seed=0, p_bad=0.3), tmp_path / "feats.json")
    taken = tmp_path / "notes.txt"
    taken.write_text("mine")
    result = cli(command, store, "-o", taken)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {taken}: exists and is a file, not a folder; choose another output path\n",
    )
    assert taken.read_text() == "mine"


def test_an_unknown_method_is_refused_before_the_store_is_read(cli, tmp_path):
    store = write_store(synthetic_store(4, 10, seed=0, p_bad=0.3), tmp_path / "feats.json")
    result = cli("train", store, "-o", tmp_path / "run", "--method", "svm")
    assert (result.exit_code, result.stderr) == (
        1,
        "error: unknown method 'svm'; choose from mlp, logreg, hgb, e2e-alexnet, e2e-resnet50, skeleton-resnet50\n",
    )


# --- a base store and kept clips ------------------------------------------------------------------

QUICK = ["--method", "logreg", "--window", "1", "--smoothing", "none"]


def clip_store(path: Path, records, label: int | None = 0) -> Path:
    """A kept clip (`predict --keep-events`) of `records`, labelled `label` by a person."""
    clip = ClipSource(source="cam.mp4", video_name=records[0].video_name, frame=records[0].frame, time_s=0.0,
                      before_s=3.0, after_s=2.0)  # fmt: skip
    frames = [record.model_copy(update={"label": label}) for record in records]
    return write_store(FeatureStore(meta=StoreMeta(clip=clip), frames=frames), path)


@pytest.fixture(scope="module")
def kept(tmp_path_factory):
    other = [record.model_copy(update={"video_name": "kept"}) for record in synthetic_store(1, 30, seed=5).frames]
    return clip_store(tmp_path_factory.mktemp("kept") / "kept_000000.json", other)


def test_train_on_a_base_store_and_kept_clips_weighs_the_clips_negatives(cli, store_path, kept, tmp_path):
    result = cli("train", store_path, kept, "-o", tmp_path / "run", *QUICK)
    assert result.exit_code == 0, result.stderr
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["meta"]["config"]["clip_stores"] == [str(kept)]
    assert [item["path"] for item in config["meta"]["inputs"]] == [str(store_path), str(kept)]
    base, clip = records_of(store_path), [r for r in records_of(kept) if r.label is not None]
    assert config["meta"]["config"]["n_frames"] == len([r for r in base if r.label is not None]) + len(clip)
    assert config["train"]["hard_negative_weight"] == HARD_NEGATIVE_WEIGHT
    _, records, _ = training_frames([store_path, kept], QUIET, 30.0, 5.0)
    weights = {record.key: record.weight for record in records}
    assert {weights[record.key] for record in clip} == {5.0}
    assert {weights[record.key] for record in base if record.label is not None} == {1.0}
    # the weight moves the fit; weight 1 is the fit of the same frames in one store, bit for bit
    fits = {}
    for weight in (1.0, 5.0):
        config = make_config(method="logreg", window=1, smoothing=None, hard_negative_weight=weight)
        _, records, _ = training_frames([store_path, kept], QUIET, 30.0, weight)
        fits[weight] = METHODS["logreg"](records, config, tmp_path, QUIET).predict_proba(base)
    merged = write_store(FeatureStore(frames=[*records_of(store_path), *records_of(kept)]), tmp_path / "one.json")
    _, one, _ = training_frames([merged], QUIET, 30.0, 5.0)
    plain = METHODS["logreg"](one, make_config(method="logreg", window=1, smoothing=None), tmp_path, QUIET)
    assert np.array_equal(fits[1.0], plain.predict_proba(base))
    assert not np.array_equal(fits[1.0], fits[5.0])


def test_a_frame_in_two_stores_is_taken_once_when_they_agree_and_refused_when_not(cli, store_path, tmp_path):
    base = records_of(store_path)
    video = [r for r in base if r.video_name == base[0].video_name]
    same = clip_store(tmp_path / "same.json", video[:5], label=None)
    agreeing = load_feature_store(same).model_copy(update={"frames": video[:5]})  # the base store's labels
    write_store(agreeing, same)
    _, records, _ = training_frames([store_path, same], QUIET, 30.0, 2.0)
    assert (
        len(records)
        == len({record.key for record in records})
        == len([r for r in records_of(store_path) if r.label is not None])
    )
    flipped = clip_store(tmp_path / "flipped.json", video[:1], label=1 - video[0].label)
    result = cli("train", store_path, flipped, "-o", tmp_path / "run", *QUICK)
    assert result.exit_code == 1
    assert result.stderr.splitlines()[-1] == (
        f"error: {flipped}: frame {video[0].key} is in {store_path} too, with label {video[0].label} there; train "
        f"on one of them, or clear it in one (`handover label {flipped} --ranges "
        f"{video[0].video_name}:{video[0].frame}-{video[0].frame}=u`)"
    )


@given(weight=st.floats(allow_nan=True, allow_infinity=True))
def test_the_hard_negative_weight_is_from_1_to_100(weight):
    if 1 <= weight <= MAX_HARD_NEGATIVE_WEIGHT:
        assert TrainConfig(hard_negative_weight=weight).hard_negative_weight == weight
    else:
        with pytest.raises(ValidationError):
            TrainConfig(hard_negative_weight=weight)


def test_a_hard_negative_weight_out_of_bounds_is_one_line(cli, store_path, kept, tmp_path):
    result = cli("train", store_path, kept, "-o", tmp_path / "run", *QUICK, "--hard-negative-weight", "0.5")
    assert result.exit_code == 1
    assert result.stderr == "error: --hard-negative-weight 0.5: must be in [1, 100]\n"


def test_the_mlp_weighs_hard_negatives_too(store_path, kept, tmp_path):
    config = make_config(method="mlp", hidden=[8], epochs=5, window=1, smoothing=None)
    base = records_of(store_path)
    fits = {}
    for weight in (1.0, 5.0):
        _, records, _ = training_frames([store_path, kept], QUIET, 30.0, weight)
        fits[weight] = fit_mlp(records, config, tmp_path, QUIET).predict_proba(base)
    assert not np.array_equal(fits[1.0], fits[5.0])


def test_a_kept_clip_nobody_marked_is_left_out_with_a_notice(store_path, kept, tmp_path, capsys):
    unmarked = clip_store(tmp_path / "unmarked.json", records_of(kept)[:3], label=None)
    reporter = Reporter(console=Console(stderr=True, width=10_000, highlight=False))
    _, records, _ = training_frames([store_path, unmarked], reporter, 30.0, 2.0)
    assert len(records) == len([r for r in records_of(store_path) if r.label is not None])
    assert f"{unmarked}: no frame is labelled, left out; mark it with `handover label {unmarked}`" in (
        capsys.readouterr().err
    )


# --- fits that fail or diverge, and numbers too large for the features ------------------------------------------------


def test_a_training_run_that_fails_after_the_fit_leaves_no_model(tmp_path, monkeypatch):
    feats = write_store(synthetic_store(2, 10, seed=0), tmp_path / "feats.json")

    def failing_score(predictor, records):
        raise InputError("scoring failed")

    monkeypatch.setattr(train_stage, "score", failing_score)
    with pytest.raises(InputError, match="^scoring failed$"):
        train_stage.train(feats, tmp_path / "run", make_config(epochs=2, hidden=[8], method="mlp"), QUIET)
    assert list((tmp_path / "run").iterdir()) == []


def test_a_diverging_fit_is_one_line_not_a_nan_model():
    records = [record for record in synthetic_store(2, 10, seed=0).frames if record.ok]
    config = make_config(representation="relative", epochs=50, hidden=[8], lr=1e30, standardize=False, method="mlp")
    with pytest.raises(InputError) as caught:
        fit_mlp(records, config, Path("."), QUIET)
    assert str(caught.value) == "training diverged at epoch 2 (the loss is not finite); lower --lr"


def test_finite_numbers_too_large_for_the_features_never_reach_a_fit():
    store = synthetic_store(1, 6, seed=0)
    record = next(record for record in store.frames if record.ok and record.keypoint_detection.selected is not None)
    record.keypoint_detection.pred_keypoints[record.keypoint_detection.selected][5][0] = 1e300
    with pytest.raises(InputError) as caught:
        feature_matrix(store.frames, "relative")
    assert str(caught.value) == (
        f"frame {record.key}: feature left_shoulder_dx is not finite; its detections hold numbers too large to "
        "compute with, re-run `handover extract` on it"
    )


# --- an MLP too large for the machine ---------------------------------------------------------------------------------


def test_an_mlp_larger_than_the_free_memory_is_refused_before_it_is_built(monkeypatch):
    records = [record for record in synthetic_store(2, 10, seed=0).frames if record.ok]
    config = make_config(method="mlp", hidden=[256, 128], epochs=1)
    monkeypatch.setattr(mlp, "free_memory", lambda device: 16 * 2**20)
    monkeypatch.setattr(mlp, "MLP", None)  # never built
    with pytest.raises(InputError) as caught:
        mlp.fit_mlp(records, config, Path("."), QUIET)
    x, _ = classifier_inputs(records, config)
    need = mlp.training_bytes(mlp.Standardiser.fit(x).transform(x).shape[1], [256, 128], 128)
    assert 8 * 2**20 < need < 16 * 2**20
    assert str(caught.value) == (
        f"--hidden 256,128: training this MLP needs about {need / 2**20:.0f} MiB of memory, more than half of the "
        "16 MiB cpu has free; give smaller layers"
    )


def test_the_memory_estimate_counts_the_weights_adam_and_a_batch():
    widths = [26, 65536, 65536, 1]
    weights = 26 * 65536 + 65536 + 65536 * 65536 + 65536 + 65536 + 1
    assert mlp.training_bytes(26, [65536, 65536], 128) == 4 * (5 * weights + 2 * 4096 * sum(widths))
    assert mlp.training_bytes(26, [65536, 65536], 128) > 80 * 2**30  # what `--hidden 65536,65536` asked for


def test_an_mlp_checkpoint_naming_huge_layers_is_refused_before_they_are_built(tmp_path, monkeypatch):
    records = [record for record in synthetic_store(2, 10, seed=0).frames if record.ok]
    checkpoint = mlp.fit_mlp(records, make_config(method="mlp", hidden=[8], epochs=1), Path("."), QUIET).checkpoint()
    inputs = checkpoint["model_args"]["n_inputs"]
    torch.save({**checkpoint, "model_args": {"n_inputs": inputs, "hidden": [65536, 65536]}}, tmp_path / "model.pt")
    monkeypatch.setattr(mlp, "MLP", None)  # never built
    with pytest.raises(InputError) as caught:
        load_predictor(tmp_path)
    assert str(caught.value) == (
        f"{tmp_path / 'model.pt'}: damaged mlp checkpoint (ValueError: state_dict.layers.0.weight is not the "
        f"65536 x {inputs} weights model_args.hidden names); train it again"
    )
