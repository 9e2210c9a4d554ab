"""The learning protocol, on tiny hand-made or synthetic stores: scoring both ways with exact numbers, no fold
leak, the split kinds, camera invariance, the scikit-learn methods' tensor checkpoints, temporal context,
module ablation, the help's names and old artifacts."""

from __future__ import annotations

import io
import json
import math
import threading
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import BOX, frame
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import roc_auc_score
from sklearn.utils._openmp_helpers import _openmp_effective_n_threads

from handover_cli import __version__
from handover_cli.config import EvalOptions, PredictConfig, SmoothingConfig, TrainConfig
from handover_cli.console import QUIET
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.errors import InputError
from handover_cli.io.store import atomic_write_json
from handover_cli.learning import choices, features, sklearn_methods
from handover_cli.learning.body_features import INVARIANT_NAMES
from handover_cli.learning.extra_features import EXTRAS
from handover_cli.learning.features import ANGLE_SENTINEL, feature_matrix, training_labels
from handover_cli.learning.fitting import fit_method
from handover_cli.learning.inputs import classifier_inputs, input_names, link_videos, mirror_record, mirrored
from handover_cli.learning.methods import BARE_FITS, METHODS, decided, load_predictor
from handover_cli.learning.metrics import rank_auc, record_labels, score
from handover_cli.learning.mlp import Standardiser, fit_mlp
from handover_cli.learning.option_values import make_config
from handover_cli.learning.sklearn_methods import fit_hgb
from handover_cli.learning.splits import make_splits
from handover_cli.schemas import FeatureStore, FrameRecord, Metrics, Split, SplitsFile, load_feature_store
from handover_cli.session.classify import PredictSession
from handover_cli.stages.evaluate import evaluate


def usable(store) -> list[FrameRecord]:
    return [record for record in store.frames if record.ok and record.label is not None]


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    return write_store(synthetic_store(6, 20, seed=0), tmp_path_factory.mktemp("store") / "feats.json")


@pytest.fixture(scope="module")
def store_records(store_path) -> list[FrameRecord]:
    return usable(FeatureStore.model_validate_json(store_path.read_text()))


class Fixed:
    """A predictor whose probabilities are given per frame key (0.5 for any other frame)."""

    def __init__(self, config, probabilities: dict[str, float]):
        self.config = config
        self.probabilities = probabilities

    def predict_proba(self, records):
        return np.asarray([self.probabilities.get(record.key, 0.5) for record in records], dtype=np.float32)

    def save(self, run_dir):
        raise AssertionError("eval never saves a model")


def register_fixed(monkeypatch, probabilities: dict[str, float] | None = None) -> list:
    """`--method fixed`: a fake method; returns the list of (fitted keys, config) of each fit."""
    fits = []

    def fit(records, config, store_dir, reporter):
        fits.append(([record.key for record in records], config))
        return Fixed(config, probabilities or {})

    monkeypatch.setitem(BARE_FITS, "fixed", fit)
    monkeypatch.setitem(METHODS, "fixed", decided("fixed"))
    return fits


def hand_made(video: str, index: int, label: int, with_object: bool = True, **detections) -> FrameRecord:
    record = frame(objects=(BOX,) if with_object else (), label=label, **detections)
    return record.model_copy(update={"video_name": video, "frame": index})


# --- scoring both ways ----------------------------------------------------------------------------------

# (video, frame, stored label, object detected, fixed probability); rule truth is 0 where no object.
TINY = [
    ("a", 0, 1, True, 0.9),  # right both ways
    ("a", 1, 1, False, 0.0),  # missed object: right under rule, a miss under stored
    ("a", 2, 1, True, 0.3),  # wrong both ways
    ("a", 3, 0, True, 0.6),  # wrong both ways
    ("b", 0, 0, False, 0.0),  # right both ways
    ("b", 1, 0, True, 0.2),  # right both ways
    ("b", 2, 1, False, 0.1),  # missed object: right under rule, a miss under stored
    ("b", 3, 1, True, 0.8),  # right both ways
]
TINY_PROBABILITIES = {f"{video}/{index}": p for video, index, _, _, p in TINY}


def tiny_records() -> list[FrameRecord]:
    return [hand_made(video, index, label, present) for video, index, label, present, _ in TINY]


def test_record_labels_and_accuracy_under_each_scoring():
    records = tiny_records()
    assert record_labels(records, "rule").tolist() == [1, 0, 1, 0, 0, 0, 0, 1]
    assert record_labels(records, "stored").tolist() == [1, 1, 1, 0, 0, 0, 1, 1]
    predictor = Fixed(make_config(), TINY_PROBABILITIES)
    rule, stored = score(predictor, records, "rule"), score(predictor, records, "stored")
    assert (rule["accuracy"], stored["accuracy"]) == (0.75, 0.5)
    assert rule["confusion"] == [[4, 1], [1, 2]] and stored["confusion"] == [[2, 1], [3, 2]]
    assert rule["roc_auc"] == pytest.approx(14 / 15) and stored["roc_auc"] == pytest.approx(9.5 / 15)


def test_eval_gives_rule_and_stored_results_with_the_exact_numbers(monkeypatch, tmp_path):
    training = [hand_made("c", index, index % 2) for index in range(4)]
    store = write_store(FeatureStore(frames=[*tiny_records(), *training]), tmp_path / "feats.json")
    splits = tmp_path / "splits.json"
    test_keys = [f"{video}/{index}" for video, index, *_ in TINY]
    atomic_write_json(
        splits,
        SplitsFile(
            split_by="video",
            n_splits=1,
            seed=0,
            splits=[Split(index=0, train=[r.key for r in training], test=test_keys)],
        ),
    )
    fits = register_fixed(monkeypatch, TINY_PROBABILITIES)
    results = evaluate(store, tmp_path / "run", EvalOptions(method=["fixed"], splits_file=splits))["video"].results
    assert [(r.representation, r.method, r.scoring) for r in results] == [
        ("geometry", "fixed", "rule"),
        ("geometry", "fixed", "stored"),
    ]
    rule, stored = results
    assert [fitted for fitted, _ in fits] == [["c/0", "c/1", "c/2", "c/3"]]
    assert (rule.mean.accuracy, stored.mean.accuracy) == (0.75, 0.5)
    assert (rule.pooled.accuracy, stored.pooled.accuracy) == (0.75, 0.5)
    assert rule.pooled.roc_auc == pytest.approx(14 / 15) and stored.pooled.roc_auc == pytest.approx(9.5 / 15)
    assert rule.splits[0].confusion == [[4, 1], [1, 2]] and stored.splits[0].confusion == [[2, 1], [3, 2]]
    assert (rule.splits[0].n_train, rule.splits[0].n_test) == (4, 8)
    by_video = {
        scoring.scoring: [(v.video, v.n, v.label_share, v.accuracy) for v in scoring.per_video] for scoring in results
    }
    assert by_video == {
        "rule": [("a", 4, 0.5, 0.5), ("b", 4, 0.25, 1.0)],
        "stored": [("a", 4, 0.75, 0.25), ("b", 4, 0.5, 0.75)],
    }
    assert [v.mean_probability for v in rule.per_video] == pytest.approx([0.45, 0.275])
    for result in results:
        assert result.interval.accuracy[0] <= result.pooled.accuracy <= result.interval.accuracy[1]
    written = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert [(r["scoring"], r["mean"]["accuracy"]) for r in written["results"]] == [("rule", 0.75), ("stored", 0.5)]


# --- no fold leak, and the split kinds ----------------------------------------------------------------


@pytest.mark.parametrize("split_by,n_splits", [("frame", 3), ("video", 3), ("paper", 3), ("video", "loo")])
def test_a_fit_never_sees_a_test_frame_and_the_threshold_is_the_configs(
    monkeypatch, tmp_path, store_path, store_records, split_by, n_splits
):
    rng = np.random.default_rng(0)
    probabilities = {record.key: float(rng.random()) for record in store_records}
    fits = register_fixed(monkeypatch, probabilities)
    # one process: the spy's list is this process's
    evaluated = evaluate(
        store_path, tmp_path, EvalOptions(method=["fixed"], split_by=split_by, splits=n_splits, jobs=1)
    )
    metrics = evaluated[split_by]
    splits = SplitsFile.model_validate_json((tmp_path / "splits.json").read_text())
    assert len(fits) == len(splits.splits) == (6 if n_splits == "loo" else 3)
    by_key = {record.key: record for record in store_records}
    rule = [result for result in metrics.results if result.scoring == "rule"][0]
    for (fitted, config), split, scored in zip(fits, splits.splits, rule.splits, strict=True):
        assert set(fitted) == set(split.train) and not set(fitted) & set(split.test)
        assert config.threshold == 0.5
        test = [by_key[key] for key in split.test]
        decisions = np.asarray([probabilities[key] for key in split.test]) >= 0.5
        truth = record_labels(test, "rule")
        assert scored.confusion == [
            [int(((truth == 0) & ~decisions).sum()), int(((truth == 0) & decisions).sum())],
            [int(((truth == 1) & ~decisions).sum()), int(((truth == 1) & decisions).sum())],
        ]


@pytest.mark.parametrize("split_by", ["frame", "video"])
def test_mlp_early_stopping_validates_on_training_frames_only(monkeypatch, tmp_path, split_by):
    store = write_store(synthetic_store(20, 5, seed=1), tmp_path / "feats.json")
    original, seen = METHODS["mlp"], []

    def spy(records, config, store_dir, reporter):
        predictor = original(records, config, store_dir, reporter)
        seen.append(({record.key for record in records}, predictor.history.val_keys, config.val_split_by))
        return predictor

    monkeypatch.setitem(METHODS, "mlp", spy)
    overrides = {"epochs": 3, "hidden": [8], "patience": 2, "val_fraction": 0.2}
    evaluate(
        store, tmp_path / "run", EvalOptions(method=["mlp"], split_by=split_by, splits=2, jobs=1), overrides=overrides
    )
    splits = SplitsFile.model_validate_json((tmp_path / "run" / "splits.json").read_text())
    for (fitted, val_keys, val_split_by), split in zip(seen, splits.splits, strict=True):
        assert val_keys and set(val_keys) < fitted == set(split.train)
        assert not set(val_keys) & set(split.test)
        assert val_split_by == split_by
        if split_by == "video":  # 10 training videos: early stopping holds out whole videos
            held = {key.split("/")[0] for key in val_keys}
            assert not held & {key.split("/")[0] for key in fitted - set(val_keys)}


def test_loo_is_one_split_per_video_each_testing_one_whole_video(monkeypatch, tmp_path, store_path, store_records):
    register_fixed(monkeypatch)
    metrics = evaluate(store_path, tmp_path, EvalOptions(method=["fixed"], splits="loo"))["video"]
    splits = SplitsFile.model_validate_json((tmp_path / "splits.json").read_text())
    frames = {}
    for record in store_records:
        frames.setdefault(record.video_name, set()).add(record.key)
    assert metrics.n_splits == splits.n_splits == len(splits.splits) == len(frames) == 6
    tested = [set(split.test) for split in splits.splits]
    assert sorted(map(sorted, tested)) == sorted(map(sorted, frames.values()))
    assert len(metrics.results[0].per_video) == 6


def labelled(labels_by_video: dict[str, list[int]]) -> list[FrameRecord]:
    return [
        FrameRecord(video_name=video, frame=index, label=label)
        for video, labels in labels_by_video.items()
        for index, label in enumerate(labels)
    ]


def test_paper_split_takes_a_fifth_of_each_class_seeded():
    videos = {f"p{i}": [1] * 55 for i in range(3)} | {"mixed": [1] * 35 + [0] * 25}
    videos |= {f"n{i}": [0] * 57 for i in range(4)}
    records = labelled(videos)
    label_of = {record.key: record.label for record in records}  # 200 frames labelled 1, 253 labelled 0
    splits = make_splits(records, "paper", 3, seed=5)
    for split in splits.splits:
        tested = Counter(label_of[key] for key in split.test)
        assert (tested[1], tested[0]) == (round(0.2 * 200), round(0.2 * 253)) == (40, 51)
        by_video = {
            side: {key.split("/")[0] for key in keys} for side, keys in (("test", split.test), ("train", split.train))
        }
        assert by_video["test"] == by_video["train"] == set(videos)
    assert make_splits(records, "paper", 3, seed=5).splits == splits.splits
    assert make_splits(records, "paper", 3, seed=6).splits != splits.splits
    assert splits.splits[0].test != splits.splits[1].test


# --- camera invariance of the default representation ------------------------------------------------------


def moved(record: FrameRecord, scale: float, dx: float, dy: float) -> FrameRecord:
    """The frame as a camera farther away or nearer (`scale`) and off-centre (`dx`, `dy` pixels) films it."""

    def box(b: list[float]) -> list[float]:
        return [b[0] * scale + dx, b[1] * scale + dy, b[2] * scale + dx, b[3] * scale + dy]

    objects, people, heads = record.object_detection, record.keypoint_detection, record.head_pose_estimation
    return record.model_copy(
        update={
            "object_detection": objects.model_copy(update={"pred_boxes": [box(b) for b in objects.pred_boxes]}),
            "keypoint_detection": people.model_copy(
                update={
                    "pred_boxes": [box(b) for b in people.pred_boxes],
                    "pred_keypoints": [
                        [[x * scale + dx, y * scale + dy, s] for x, y, s in person] for person in people.pred_keypoints
                    ],
                }
            ),
            "head_pose_estimation": heads.model_copy(
                update={"predictions": [pose.model_copy(update={"box": box(pose.box)}) for pose in heads.predictions]}
            ),
        }
    )


CAMERAS = {
    "farther": lambda records: [moved(record, 0.5, 0.0, 0.0) for record in records],
    "off-centre": lambda records: [moved(record, 1.0, 300.0, -50.0) for record in records],
    "mirrored": mirrored,
}


@pytest.fixture(scope="module")
def unseen() -> list[FrameRecord]:
    return usable(synthetic_store(4, 20, seed=5))


@pytest.fixture(scope="module")
def default_hgb(store_records, tmp_path_factory):
    """The default model (geometry, hgb, window chosen on the training videos), fitted as train fits it."""
    return fit_method(store_records, make_config(), tmp_path_factory.mktemp("hgb") / "feats.json", QUIET)


INVARIANT_REPRESENTATIONS = [name for name, rep in features.REPRESENTATIONS.items() if rep.camera_invariant]


@pytest.mark.parametrize("representation", INVARIANT_REPRESENTATIONS)
@pytest.mark.parametrize("camera", CAMERAS)
def test_the_camera_invariant_representations_do_not_depend_on_the_camera(unseen, camera, representation):
    original, _ = feature_matrix(unseen, representation)
    np.testing.assert_allclose(feature_matrix(CAMERAS[camera](unseen), representation)[0], original, atol=1e-4)


@pytest.mark.parametrize("camera", CAMERAS)
def test_the_default_models_decisions_do_not_depend_on_the_camera(default_hgb, unseen, camera):
    assert default_hgb.config.representation == TrainConfig().representation == "geometry"
    assert features.REPRESENTATIONS["geometry"].camera_invariant
    copies = CAMERAS[camera](unseen)
    decisions = default_hgb.predict_proba(unseen) >= 0.5
    assert 0 < decisions.sum() < len(decisions)
    assert np.array_equal(default_hgb.predict_proba(copies) >= 0.5, decisions)


@pytest.mark.parametrize("camera", CAMERAS)
def test_the_papers_absolute_representation_depends_on_the_camera(unseen, camera):
    original, _ = feature_matrix(unseen, "absolute")
    assert not np.allclose(feature_matrix(CAMERAS[camera](unseen), "absolute")[0], original, atol=1e-4)


@settings(max_examples=40, deadline=None)
@given(
    scale=st.floats(0.25, 4.0),
    dx=st.floats(-1000.0, 1000.0),
    dy=st.floats(-1000.0, 1000.0),
    mirror=st.booleans(),
)
def test_invariant_features_hold_for_any_camera_distance_and_position(unseen, scale, dx, dy, mirror):
    records = unseen[:20]
    copies = [moved(mirror_record(record) if mirror else record, scale, dx, dy) for record in records]
    for representation in ("geometry", "invariant"):
        np.testing.assert_allclose(
            feature_matrix(copies, representation)[0], feature_matrix(records, representation)[0], atol=1e-4
        )


# --- scikit-learn methods: tensors only, the same numbers as scikit-learn -------------------------------


@pytest.fixture(scope="module")
def with_sentinels(store_records):
    """`relative` inputs hold the -999 sentinel (no face, no object); the no-object rule off, so every
    probability is the model's own."""
    config = make_config(representation="relative", no_object_rule=False)
    x, _ = classifier_inputs(store_records, config)
    assert (x == ANGLE_SENTINEL).any(axis=1).sum() >= 5
    return config, x, training_labels(store_records, False).astype(int)


@pytest.fixture(scope="module")
def fitted_pairs(store_records, with_sentinels, tmp_path_factory):
    """Each method's predictor, and scikit-learn's own model fitted as the method fits it, with the
    function that makes its inputs."""
    config, x, y = with_sentinels
    folder = tmp_path_factory.mktemp("sk")
    hgb = HistGradientBoostingClassifier(**sklearn_methods.HGB_SETTINGS, early_stopping=False, random_state=0)
    standardiser = Standardiser.fit(x)
    logreg = LogisticRegression(**sklearn_methods.LOGREG_SETTINGS, random_state=0)
    with sklearn_methods.one_thread():  # as the methods fit: many OpenMP threads crawl on a busy machine
        hgb.fit(x, y)
        logreg.fit(standardiser.transform(x), y)
    return {
        "hgb": (METHODS["hgb"](store_records, config, folder, QUIET), hgb, lambda rows: rows),
        "logreg": (METHODS["logreg"](store_records, config, folder, QUIET), logreg, standardiser.transform),
    }


@pytest.mark.parametrize("method", ["hgb", "logreg"])
def test_tensor_checkpoint_predictions_equal_scikit_learns(fitted_pairs, store_records, with_sentinels, method):
    predictor, model, prepare = fitted_pairs[method]
    _, x, _ = with_sentinels
    with sklearn_methods.one_thread():
        expected = model.predict_proba(prepare(x))[:, 1]
    np.testing.assert_allclose(predictor.predict_proba(store_records), expected, rtol=0, atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(
    method=st.sampled_from(["hgb", "logreg"]),
    rows=st.lists(
        st.lists(st.one_of(st.just(ANGLE_SENTINEL), st.floats(-1000.0, 1000.0, width=32)), min_size=26, max_size=26),
        min_size=1,
        max_size=8,
    ),
)
def test_tensor_predictions_equal_scikit_learns_on_any_inputs(fitted_pairs, method, rows):
    predictor, model, prepare = fitted_pairs[method]
    x = np.asarray(rows, dtype=np.float32)
    probabilities = 1 / (1 + np.exp(-np.clip(predictor.logits(x), -60, 60)))
    with sklearn_methods.one_thread():
        expected = model.predict_proba(prepare(x))[:, 1]
    np.testing.assert_allclose(probabilities, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize("method", ["hgb", "logreg"])
def test_sklearn_methods_round_trip_through_train_and_predict(cli, store_path, store_records, tmp_path, method):
    run = tmp_path / "run"
    # per frame, so the probabilities are the fitted classifier's own (a window would average them)
    result = cli("train", store_path, "-o", run, "--method", method, "-r", "relative", "--window", "1")
    assert result.exit_code == 0, result.stderr
    checkpoint = torch.load(run / "model.pt", weights_only=True)
    assert checkpoint["method"] == method and checkpoint["representation"] == "relative"
    assert all(isinstance(value, torch.Tensor) for value in checkpoint["parameters"].values())
    in_memory = METHODS[method](store_records, make_config(representation="relative", method=method), tmp_path, QUIET)
    loaded = load_predictor(run)
    ok = [record for record in store_records if record.ok]
    assert loaded.predict_proba(ok).tolist() == in_memory.predict_proba(ok).tolist()
    out = tmp_path / "predictions.jsonl"
    assert cli("predict", store_path, "-m", run, "-o", out, "--no-events").exit_code == 0
    lines = {line["key"]: line["probability"] for line in map(json.loads, out.read_text().splitlines())}
    assert [lines[record.key] for record in ok] == in_memory.predict_proba(ok).tolist()


# --- temporal context ---------------------------------------------------------------------------------


def two_videos() -> list[FrameRecord]:
    """Videos a and b interleaved; the object moves 10 px right per frame of a; a/2 has no face."""

    def shifted(video: str, index: int, offset: float, yaw: float | None) -> FrameRecord:
        box = [BOX[0] + offset, BOX[1], BOX[2] + offset, BOX[3]]
        faces = () if yaw is None else ([yaw, -5.0, 2.5],)
        record = frame(objects=(box,), faces=faces, label=1)
        return record.model_copy(update={"video_name": video, "frame": index})

    a = [shifted("a", i, 10.0 * i, yaw) for i, yaw in enumerate([10.0, 20.0, None, 40.0])]
    b = [shifted("b", i, 100.0 * (i + 1), 10.0) for i in range(2)]
    return [a[0], b[0], a[1], b[1], a[2], a[3]]


def context_columns(records: list[FrameRecord], *names: str) -> list[list[float]]:
    link_videos(records)
    x, columns = classifier_inputs(records, make_config(representation="absolute", context=2))
    return [x[:, columns.index(name)].tolist() for name in names]


def test_context_averages_the_frame_and_its_two_predecessors_of_the_same_video_only():
    # rows: a/0, b/0, a/1, b/1, a/2, a/3; object centre x: a 120, 130, 140, 150; b 220, 320
    cx_mean, cx_delta, yaw_mean, yaw_delta = context_columns(
        two_videos(), "object_cx_mean2", "object_cx_delta2", "yaw_mean2", "yaw_delta2"
    )
    assert cx_mean == [120.0, 220.0, 125.0, 270.0, 130.0, 140.0]
    assert cx_delta == [0.0, 0.0, 5.0, 50.0, 10.0, 10.0]
    # a/2's missing yaw (the sentinel) is left out of the means; its delta is 0
    assert yaw_mean == [10.0, 10.0, 15.0, 10.0, 15.0, 30.0]
    assert yaw_delta == [0.0, 0.0, 5.0, 0.0, 0.0, 10.0]


def test_context_looks_back_only():
    (everything,) = context_columns(two_videos(), "object_cx_mean2")
    earlier = [record for record in two_videos() if (record.video_name, record.frame) != ("a", 3)]
    (without_last,) = context_columns(earlier, "object_cx_mean2")
    assert without_last == everything[:5]


def test_predict_gives_evals_probabilities_for_a_context_model(cli, monkeypatch, store_path, tmp_path):
    original, seen = METHODS["hgb"], []

    def spy(records, config, store_dir, reporter):
        predictor = original(records, config, store_dir, reporter)
        inner = predictor.predict_proba

        def recorded(test):
            probabilities = inner(test)
            seen.append((predictor, [record.key for record in test], probabilities.tolist()))
            return probabilities

        predictor.predict_proba = recorded
        return predictor

    monkeypatch.setitem(METHODS, "hgb", spy)
    # window and rule given: no inner fits to choose them, so the first fit seen is split 0's
    given = {"context": 2, "window": 1, "smoothing": SmoothingConfig()}
    evaluate(store_path, tmp_path / "eval", EvalOptions(split_by="video", splits=2, jobs=1), overrides=given)
    predictor, keys, probabilities = seen[0]
    assert predictor.config.context == 2 and len(keys) > 20
    predictor.save(tmp_path / "model")
    out = tmp_path / "predictions.jsonl"
    assert cli("predict", store_path, "-m", tmp_path / "model", "-o", out, "--no-events").exit_code == 0
    lines = {line["key"]: line["probability"] for line in map(json.loads, out.read_text().splitlines())}
    assert [lines[key] for key in keys] == probabilities


def test_a_video_classified_a_frame_at_a_time_keeps_its_context(store_path, tmp_path):
    """predict feeds a video's frames one by one (as they are decoded): context must still reach back."""
    records = [record for record in load_feature_store(store_path).frames if record.ok]
    link_videos(records)
    config = make_config(context=2, method="hgb", window=1)
    predictor = METHODS["hgb"](records, config, tmp_path, QUIET)
    video = [record for record in records if record.video_name == records[0].video_name]
    expected = predictor.predict_proba(video).tolist()
    out = io.StringIO()
    session = PredictSession(predictor, PredictConfig(model=tmp_path, events=False), out, None)
    for record in video:
        decoded = record.model_copy()
        decoded.previous = None  # as a frame freshly decoded from the video
        session.run([decoded], None, [None], from_video=True)
    assert [json.loads(line)["probability"] for line in out.getvalue().splitlines()] == expected


# --- module ablation ------------------------------------------------------------------------------------

ARM = ["upper_arm", "forearm", "extension", "extension_ratio", "elbow_cosine", "wrist_dx", "wrist_dy", "elbow_dy"]
MODULE_COLUMNS = {
    "object": ["object_present", "object_w", "object_h", "object_size", "object_dx", "object_dy", "object_dy_nose"]
    + ["holding_wrist_object_distance", "other_wrist_object_distance"],
    "keypoints": ["person_present", "shoulder_over_height", "shoulder_over_width", "eye_distance"]
    + [f"{arm}_{name}" for arm in ("holding", "other") for name in ARM],
    "head-pose": ["face_present", "yaw_to_holding_side", "abs_yaw", "pitch_scaled", "roll_to_holding_side"],
    "confidences": [f"{arm}_{joint}_confidence" for arm in ("holding", "other") for joint in ("wrist", "elbow")]
    + ["mean_confidence"],
}


def test_the_modules_share_the_invariant_columns_out():
    assert sorted(name for names in MODULE_COLUMNS.values() for name in names) == sorted(INVARIANT_NAMES)
    assert set(MODULE_COLUMNS) == set(choices.MODULES)


@pytest.mark.parametrize("module", choices.MODULES)
def test_without_removes_exactly_its_modules_columns(unseen, module):
    config = make_config(representation="invariant", without=[module])
    kept = [name for name in INVARIANT_NAMES if name not in MODULE_COLUMNS[module]]
    assert input_names(config, INVARIANT_NAMES) == kept
    x, names = classifier_inputs(unseen, config)
    full, _ = feature_matrix(unseen, "invariant")
    assert names == kept
    np.testing.assert_array_equal(x, full[:, [INVARIANT_NAMES.index(name) for name in kept]])


@pytest.mark.parametrize("command", ["train", "eval"])
def test_an_unknown_module_is_one_line(cli, store_path, tmp_path, command):
    result = cli(command, store_path, "-o", tmp_path / "run", "--without", "object", "--without", "nose")
    assert result.exit_code == 1
    assert result.stderr == ("error: --without 'nose': must be 'object', 'keypoints', 'head-pose' or 'confidences'\n")
    assert not (tmp_path / "run").exists()


# --- the names in the help, and the registries ------------------------------------------------------------


@pytest.mark.parametrize("command", ["train", "eval"])
def test_help_lists_every_representation_and_method(cli, monkeypatch, command):
    monkeypatch.setenv("COLUMNS", "300")
    text = " ".join(cli(command, "--help").stdout.split())
    assert (
        f"Feature representation: {', '.join(choices.REPRESENTATIONS)}; each takes extras of --profile realtime "
        "stores: NAME+reach+hands." in text
    )
    assert f"Classifier: {', '.join(choices.METHODS)}." in text


def test_the_choices_name_the_registries():
    assert set(choices.REPRESENTATIONS) == set(features.REPRESENTATIONS)
    assert list(choices.EXTRAS) == list(EXTRAS)
    assert set(choices.METHODS) == set(METHODS)
    assert TrainConfig().representation in features.REPRESENTATIONS and TrainConfig().method in METHODS
    modules = {features.feature_module(name) for rep in features.REPRESENTATIONS.values() for name in rep.names}
    assert modules == set(choices.MODULES)


# --- old artifacts keep loading ----------------------------------------------------------------------------


def test_metrics_without_scoring_load_as_stored(monkeypatch, store_path, tmp_path):
    register_fixed(monkeypatch)
    evaluate(store_path, tmp_path, EvalOptions(method=["fixed"], splits=1))
    data = json.loads((tmp_path / "metrics.json").read_text())
    data["results"] = [
        {name: value for name, value in result.items() if name not in ("scoring", "pooled", "per_video", "interval")}
        for result in data["results"]
        if result["scoring"] == "stored"
    ]
    old = Metrics.model_validate(data)
    assert [(r.scoring, r.pooled, r.per_video, r.interval) for r in old.results] == [("stored", None, [], None)]


def test_an_mlp_checkpoint_from_before_context_without_and_augment_loads_and_predicts(store_records, tmp_path):
    predictor = fit_mlp(store_records, make_config(method="mlp", epochs=2, hidden=[4]), tmp_path, QUIET)
    checkpoint = predictor.checkpoint()
    for name in ("context", "without", "augment"):
        del checkpoint["config"][name]
    (tmp_path / "old").mkdir()
    torch.save(checkpoint, tmp_path / "old" / "model.pt")
    loaded = load_predictor(tmp_path / "old")
    assert (loaded.config.context, loaded.config.without, loaded.config.augment) == (0, [], [])
    assert loaded.predict_proba(store_records).tolist() == predictor.predict_proba(store_records).tolist()


# --- the library's own fixes -------------------------------------------------------------------------


def test_hgb_fits_on_one_thread(monkeypatch, tmp_path):
    # OpenMP's threads spin against each other on a busy machine (a kwan2020 fit took 13 s instead of 1 s), and
    # the gradient sums would depend on the number of cores.
    threads = []

    class Spy(sklearn_methods.HistGradientBoostingClassifier):
        def fit(self, x, y, sample_weight=None):
            threads.append(_openmp_effective_n_threads())
            return super().fit(x, y, sample_weight=sample_weight)

    monkeypatch.setattr(sklearn_methods, "HistGradientBoostingClassifier", Spy)
    sklearn_methods.fit_hgb(usable(synthetic_store(2, 20, seed=0)), make_config(), tmp_path, QUIET)
    assert threads == [1]


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 1), st.sampled_from([0.0, 0.25, 0.5, 0.5, 0.75, 1.0])), min_size=2, max_size=40)
)
def test_the_bootstrap_auc_is_roc_auc_score(pairs):
    labels = np.asarray([label for label, _ in pairs])
    scores = np.asarray([score for _, score in pairs], dtype=np.float32)
    if len(set(labels.tolist())) < 2:
        return
    assert rank_auc(labels, scores) == pytest.approx(roc_auc_score(labels, scores), abs=1e-12)


@pytest.mark.parametrize("method", ["hgb", "logreg", "mlp"])
def test_every_fitted_and_loaded_predictor_carries_its_history_and_decision(method, store_records, tmp_path):
    config = TrainConfig(method=method, epochs=2, window=3, smoothing=None)
    fitted = METHODS[method](store_records, config, tmp_path, QUIET)
    assert fitted.decision is None  # nothing was chosen: window and rule were given
    assert len(fitted.history.train_loss) == (2 if method == "mlp" else 0)
    fitted.save(tmp_path)
    loaded = load_predictor(tmp_path)
    assert loaded.decision is None and loaded.history.val_keys == []


# --- checkpoints that disagree with themselves ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def checkpoint() -> dict:
    records = [record for record in synthetic_store(2, 10, seed=0).frames if record.ok]
    config = make_config(representation="relative", epochs=2, hidden=[8], method="mlp")
    return fit_mlp(records, config, Path("."), QUIET).checkpoint()


def _set_absolute(checkpoint: dict) -> None:
    checkpoint["representation"] = checkpoint["config"]["representation"] = "absolute"


def _set_absolute_names(checkpoint: dict) -> None:
    from handover_cli.learning.features import REPRESENTATIONS

    _set_absolute(checkpoint)
    checkpoint["feature_names"] = list(REPRESENTATIONS["absolute"].names)


@pytest.mark.parametrize(
    "change,problem",
    [
        (
            lambda c: c["config"].update(representation="absolute"),
            "field '<top level>': Value error, representation 'relative' disagrees with config.representation "
            "'absolute'",
        ),
        (
            lambda c: c.update(threshold=0.3),
            "field '<top level>': Value error, threshold 0.3 disagrees with config.threshold 0.5",
        ),
        (lambda c: c.update(threshold=math.nan), "field 'threshold': Input should be a finite number"),
        (lambda c: c.update(threshold=1.5), "field 'threshold': Input should be less than or equal to 1"),
        (
            lambda c: (c.update(threshold=-0.1), c["config"].update(threshold=-0.1)),
            # config.threshold is refused too, since TrainConfig bounds it
            "field 'threshold': Input should be greater than or equal to 0 (+1 more)",
        ),
        (
            _set_absolute,
            "ValueError: feature_names are not the 29 features of representation 'absolute'",
        ),
        (
            _set_absolute_names,
            "ValueError: normalisation mean and std must hold 29 values, one per feature",
        ),
        (
            lambda c: c["model_args"].update(n_inputs=99),
            "ValueError: model_args.n_inputs is 99 but representation 'relative' gives {inputs} inputs",
        ),
        (
            lambda c: c["state_dict"]["layers.0.weight"].__setitem__((0, 0), math.nan),
            "ValueError: checkpoint.state_dict.layers.0.weight holds NaN or infinite values",
        ),
        (
            lambda c: c["normalisation"]["std"].__setitem__(0, math.inf),
            "ValueError: checkpoint.normalisation.std holds NaN or infinite values",
        ),
    ],
)
def test_a_checkpoint_that_disagrees_with_itself_is_the_damaged_line(tmp_path, checkpoint, change, problem):
    changed = {
        **checkpoint,
        "config": dict(checkpoint["config"]),
        "model_args": dict(checkpoint["model_args"]),
        "normalisation": {k: v.clone() if torch.is_tensor(v) else v for k, v in checkpoint["normalisation"].items()},
        "state_dict": {k: v.clone() for k, v in checkpoint["state_dict"].items()},
    }
    change(changed)
    torch.save(changed, tmp_path / "model.pt")
    with pytest.raises(InputError) as caught:
        load_predictor(tmp_path)
    inputs = checkpoint["model_args"]["n_inputs"]
    assert (
        str(caught.value)
        == f"{tmp_path / 'model.pt'}: damaged mlp checkpoint ({problem.format(inputs=inputs)}); train it again"
    )


def test_the_unchanged_checkpoint_loads(tmp_path, checkpoint):
    torch.save(checkpoint, tmp_path / "model.pt")
    assert load_predictor(tmp_path).config.threshold == 0.5


def test_image_method_checkpoints_go_through_the_same_header_check(tmp_path):
    from handover_cli.learning.image_methods import IMAGE_LOADERS

    method = next(iter(IMAGE_LOADERS))
    config = TrainConfig(method=method, threshold=0.5).model_dump()
    torch.save({"format": 1, "method": method, "threshold": math.inf, "config": config}, tmp_path / "model.pt")
    with pytest.raises(InputError) as caught:
        load_predictor(tmp_path)
    assert str(caught.value) == (
        f"{tmp_path / 'model.pt'}: damaged {method} checkpoint (field 'threshold': Input should be a finite number); "
        "train it again"
    )


# --- damaged hgb trees and checkpoint formats -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hgb_checkpoint() -> dict:
    records = [record for record in synthetic_store(3, 20, seed=0).frames if record.ok]
    return fit_hgb(records, make_config(method="hgb", window=1), Path("."), QUIET).checkpoint()


def _inner_root(parameters: dict) -> int:
    return next(int(root) for root in parameters["roots"] if not parameters["leaf"][root])


def _set(name: str, value):
    def change(parameters: dict) -> None:
        parameters[name][_inner_root(parameters)] = value

    return change


def _cycle(parameters: dict) -> None:
    root = _inner_root(parameters)
    parameters["left"][root] = parameters["right"][root] = root


def _replace(name: str, make):
    def change(parameters: dict) -> None:
        parameters[name] = make(parameters[name])

    return change


def _load_within(path: Path, seconds: float = 20) -> BaseException | None:
    """What loading `path` raised (None: it loaded); fails the test if loading does not end (today's cycle)."""
    outcome: list[BaseException | None] = []

    def load() -> None:
        try:
            load_predictor(path)
            outcome.append(None)
        except BaseException as err:  # noqa: BLE001 - handed to the test
            outcome.append(err)

    worker = threading.Thread(target=load, daemon=True)
    worker.start()
    worker.join(seconds)
    assert outcome, f"loading {path} did not end within {seconds} s"
    return outcome[0]


@pytest.mark.parametrize(
    "change,problem",
    [
        (_cycle, "a split's left child is not a later node of 0..{last}"),
        (_set("right", 10**9), "a split's right child is not a later node of 0..{last}"),
        (_set("left", -1), "a split's left child is not a later node of 0..{last}"),
        (_set("feature", 5000), "a split's feature is not one of the {inputs} inputs 0..{top}"),
        (_set("feature", -1), "a split's feature is not one of the {inputs} inputs 0..{top}"),
        (_replace("value", lambda value: value[:-1]), "value is not {nodes} numbers"),
        (_replace("left", lambda left: left.double()), "left is not {nodes} integers"),
        (_replace("roots", lambda roots: roots[:0]), "roots are not one or more nodes of 0..{last}"),
        (_replace("roots", lambda roots: roots - 1), "roots are not one or more nodes of 0..{last}"),
        (_replace("baseline", lambda baseline: baseline[:0]), "baseline is not 1 numbers"),
    ],
    ids=(
        "cycle child-1e9 child-negative feature-5000 feature-negative value-short left-float roots-empty "
        "root-negative baseline-empty"
    ).split(),
)
def test_a_damaged_tree_is_the_damaged_checkpoint_line(tmp_path, hgb_checkpoint, change, problem):
    parameters = {name: value.clone() for name, value in hgb_checkpoint["parameters"].items()}
    nodes, inputs = len(parameters["leaf"]), len(hgb_checkpoint["feature_names"])
    change(parameters)
    torch.save({**hgb_checkpoint, "parameters": parameters}, tmp_path / "model.pt")
    error = _load_within(tmp_path)
    assert isinstance(error, InputError), error
    words = problem.format(last=nodes - 1, nodes=nodes, inputs=inputs, top=inputs - 1)
    assert (
        str(error)
        == f"{tmp_path / 'model.pt'}: damaged hgb checkpoint (ValueError: hgb trees: {words}); train it again"
    )


def test_the_unchanged_trees_load(tmp_path, hgb_checkpoint):
    torch.save(hgb_checkpoint, tmp_path / "model.pt")
    assert _load_within(tmp_path) is None


def test_a_format_that_is_not_a_number_is_damage_not_another_version(tmp_path, hgb_checkpoint):
    torch.save({**hgb_checkpoint, "format": "1"}, tmp_path / "model.pt")
    with pytest.raises(InputError) as caught:
        load_predictor(tmp_path)
    assert str(caught.value) == (
        f"{tmp_path / 'model.pt'}: damaged checkpoint (format '1' is not the format number 1 that handover "
        f"{__version__} writes); train the model again"
    )
