"""Artifact schemas: round-trips, strictness, error lines, and the authors' legacy feature-store layout."""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from pathlib import Path

import pytest
from helpers import NON_FINITE, Cli
from hypothesis import given, settings
from hypothesis import strategies as st

from handover_cli import __version__
from handover_cli.dev.synthetic import legacy_items, synthetic_store
from handover_cli.errors import SchemaError
from handover_cli.io.store import atomic_write_json, load_artifact
from handover_cli.schemas import (
    ArtifactMeta,
    FeatureStore,
    FrameRecord,
    FramesManifest,
    HeadPose,
    HeadPoseEstimation,
    InputFile,
    KeypointDetection,
    LabelEvent,
    LabelsAudit,
    ManifestFrame,
    ManifestVideo,
    MethodResult,
    Metrics,
    MetricValues,
    ModelInfo,
    ObjectDetection,
    RunConfig,
    Split,
    SplitMetrics,
    SplitsFile,
    StoreMeta,
    TrainConfig,
    load_feature_store,
    load_frames_manifest,
)

LEGACY_SAMPLE = Path(__file__).parent / "data" / "legacy_sample.json"
META = ArtifactMeta(
    created_at="2026-01-02T03:04:05+00:00",
    command="handover test",
    config={"every": 10},
    inputs=[InputFile(path="clip.mp4", sha256="ab" * 32)],
)
PERSON = [[float(10 + i), float(20 + i), 0.5] for i in range(17)]


def record(video: str = "clip", frame: int = 0) -> FrameRecord:
    return FrameRecord(
        video_name=video,
        frame=frame,
        file=f"frames/{video}/{video}_{frame:06d}.jpg",
        sha256="cd" * 32,
        width=64,
        height=48,
        time_s=frame / 30,
        label=1,
        object_detection=ObjectDetection(
            pred_boxes=[[1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 10.0, 10.0]],
            scores=[0.5, 0.9],
            labels=["cup", "apple"],
            selected=1,
        ),
        keypoint_detection=KeypointDetection(
            pred_boxes=[[0.0, 0.0, 40.0, 48.0]], scores=[0.99], pred_keypoints=[PERSON], selected=0
        ),
        head_pose_estimation=HeadPoseEstimation(
            predictions=[HeadPose(yaw=1.5, pitch=-2.0, roll=0.25, box=[10.0, 5.0, 20.0, 15.0], score=0.98)], selected=0
        ),
    )


def split_metrics() -> SplitMetrics:
    return SplitMetrics(
        accuracy=0.9, precision=0.8, recall=0.75, f1=0.77, roc_auc=None, n_train=8, n_test=2, confusion=[[1, 0], [0, 1]]
    )


def examples() -> dict[str, object]:
    values = MetricValues(accuracy=0.9, precision=0.8, recall=0.75, f1=0.77, roc_auc=0.5)
    return {
        "frames_manifest": FramesManifest(
            meta=META,
            videos=[
                ManifestVideo(
                    name="clip",
                    path="/data/clip.mp4",
                    sha256="ab" * 32,
                    fps=29.97,
                    frame_count=300,
                    width=64,
                    height=48,
                    config={"every": 10, "fps": None},
                    frames=[ManifestFrame(index=10, time_s=10 / 29.97, file="clip/clip_000010.jpg", sha256="ef" * 32)],
                )
            ],
        ),
        "feature_store": FeatureStore(
            meta=StoreMeta(
                **META.model_dump(),
                models=[ModelInfo(role="object", name="fasterrcnn_resnet50_fpn", weights="COCO_V1")],
                object_classes=["apple", "cup"],
            ),
            frames=[
                record("clip", 0),
                record("clip", 10),
                FrameRecord(video_name="other", frame=0, status="unreadable"),
            ],
        ),
        "labels": LabelsAudit(
            meta=META,
            store="feats.json",
            events=[
                LabelEvent(key="clip/0", label=1, previous=None, source="csv:labels.csv:2", user="ana", time="t"),
                LabelEvent(key="clip/0", label=None, previous=1, source="clear", user="ana", time="t"),
            ],
        ),
        "run_config": RunConfig(meta=META, train=TrainConfig(hidden=[32], seed=7, extra={"image_size": 224})),
        "splits": SplitsFile(
            meta=META,
            split_by="video",
            n_splits=1,
            seed=3,
            splits=[Split(index=0, train=["clip/0"], test=["other/0"])],
        ),
        "metrics": Metrics(
            meta=META,
            split_by="frame",
            n_splits=1,
            seed=3,
            results=[
                MethodResult(representation="relative", method="mlp", mean=values, std=values, splits=[split_metrics()])
            ],
        ),
    }


@pytest.mark.parametrize("kind", list(examples()))
def test_round_trip_through_an_atomic_file(tmp_path, kind):
    artifact = examples()[kind]
    path = tmp_path / f"{kind}.json"
    atomic_write_json(path, artifact)
    loaded = load_artifact(path, type(artifact))
    assert loaded == artifact
    data = json.loads(path.read_text())
    assert (data["schema_version"], data["kind"]) == (3 if kind == "feature_store" else 1, kind)
    assert data["meta"]["toolkit_version"] == __version__
    assert data["meta"]["inputs"] == [{"path": "clip.mp4", "sha256": "ab" * 32}]


def test_new_meta_records_version_time_and_command():
    meta = ArtifactMeta()
    assert meta.toolkit_version == __version__
    assert meta.created_at.endswith("+00:00") and meta.command.startswith("handover")
    assert (meta.config, meta.inputs) == ({}, [])


def test_empty_detections_are_empty_lists_not_none():
    data = json.loads(FrameRecord(video_name="clip", frame=0).model_dump_json())
    assert data["object_detection"] == {"pred_boxes": [], "scores": [], "labels": [], "selected": None}
    assert data["keypoint_detection"] == {"pred_boxes": [], "scores": [], "pred_keypoints": [], "selected": None}
    assert data["head_pose_estimation"] == {"predictions": [], "selected": None}


@pytest.mark.parametrize(
    "where",
    [
        (),
        ("meta",),
        ("frames", 1),
        ("frames", 1, "object_detection"),
        ("frames", 1, "head_pose_estimation", "predictions", 0),
    ],
)
def test_unknown_fields_are_rejected_with_their_path(tmp_path, where):
    data = json.loads(examples()["feature_store"].model_dump_json())
    container = data
    for step in where:
        container = container[step]
    container["surprise"] = 1
    path = tmp_path / "feats.json"
    path.write_text(json.dumps(data))
    with pytest.raises(SchemaError) as caught:
        load_feature_store(path)
    location = ".".join(map(str, [*where, "surprise"]))
    record = data["frames"][1]
    # A problem inside one frame's record names that frame by its key too.
    frame = f": frame {record['video_name']}/{record['frame']}" if where[:1] == ("frames",) else ""
    assert str(caught.value) == f"{path}{frame}: field '{location}': Extra inputs are not permitted"


@pytest.mark.parametrize("kind", ["frames_manifest", "labels", "run_config", "splits", "metrics"])
def test_every_artifact_rejects_unknown_fields(tmp_path, kind):
    artifact = examples()[kind]
    data = json.loads(artifact.model_dump_json())
    data["surprise"] = True
    path = tmp_path / "artifact.json"
    path.write_text(json.dumps(data))
    with pytest.raises(SchemaError) as caught:
        load_artifact(path, type(artifact))
    assert str(caught.value) == f"{path}: field 'surprise': Extra inputs are not permitted"


@pytest.mark.parametrize(
    "change,message",
    [
        (
            lambda d: d["frames"][0].update(frame=-1),
            "field 'frames.0.frame': Input should be greater than or equal to 0",
        ),
        (lambda d: d["frames"][0].pop("video_name"), "field 'frames.0.video_name': Field required"),
        (lambda d: d["frames"][0].update(label=2), "frame clip/0: field 'frames.0.label': Input should be 0 or 1"),
        (
            lambda d: d["frames"][0]["object_detection"]["pred_boxes"][0].pop(),
            "frame clip/0: field 'frames.0.object_detection.pred_boxes.0': List should have at least 4 items after "
            "validation, not 3",
        ),
        (
            lambda d: d["frames"][0]["keypoint_detection"].update(selected=3),
            "frame clip/0: field 'frames.0.keypoint_detection': Value error, keypoint_detection.selected=3 but there "
            "are 1 detections",
        ),
        (
            lambda d: d["frames"][0]["object_detection"]["scores"].pop(),
            "frame clip/0: field 'frames.0.object_detection': Value error, pred_boxes, scores and labels must have one "
            "entry per detection",
        ),
        (
            lambda d: d["frames"][1].update(frame=0),
            "field '<top level>': Value error, frame key 'clip/0' appears twice",
        ),
        (
            lambda d: (d["frames"][0].update(frame=-1), d["frames"][1].update(frame=-2)),
            "field 'frames.0.frame': Input should be greater than or equal to 0 (+1 more)",
        ),
    ],
)
def test_feature_store_errors_name_the_file_and_the_field(tmp_path, change, message):
    data = json.loads(examples()["feature_store"].model_dump_json())
    change(data)
    path = tmp_path / "feats.json"
    path.write_text(json.dumps(data))
    with pytest.raises(SchemaError) as caught:
        load_feature_store(path)
    assert str(caught.value) == f"{path}: {message}"


@pytest.mark.parametrize("version", [4, 0, None])
def test_another_schema_version_is_refused(tmp_path, version):
    data = json.loads(examples()["feature_store"].model_dump_json())
    data["schema_version"] = version
    path = tmp_path / "feats.json"
    path.write_text(json.dumps(data))
    with pytest.raises(SchemaError) as caught:
        load_feature_store(path)
    assert str(caught.value) == (
        f"{path}: schema_version {version!r} is not supported by handover {__version__} (expects 1, 2 or 3); "
        "re-create the file with this version"
    )


def test_a_file_of_another_kind_is_not_a_feature_store(tmp_path):
    path = tmp_path / "frames.json"
    atomic_write_json(path, examples()["frames_manifest"])
    with pytest.raises(SchemaError) as caught:
        load_feature_store(path)
    assert str(caught.value) == (
        f"{path}: not a feature store (kind 'frames_manifest'); give the JSON that `handover extract` wrote"
    )


@pytest.mark.parametrize(
    "text,what",
    [('{"a": 1}', "an object with no kind or schema_version"), ("null", "a JSON null"), ("3", "a JSON number"),
     ('"feats"', "a JSON string"), ("true", "a JSON true")],
)  # fmt: skip
def test_json_that_is_no_artifact_is_not_a_feature_store(tmp_path, text, what):
    """Not 'schema_version None is not supported ... re-create the file with this version', nor 'kind NoneType'."""
    path = tmp_path / "feats.json"
    path.write_text(text)
    with pytest.raises(SchemaError) as caught:
        load_feature_store(path)
    assert str(caught.value) == f"{path}: not a feature store ({what}); give the JSON that `handover extract` wrote"


def test_frames_manifest_loader(tmp_path):
    path = tmp_path / "frames.json"
    atomic_write_json(path, examples()["frames_manifest"])
    assert load_frames_manifest(path) == examples()["frames_manifest"]
    atomic_write_json(path, examples()["labels"])
    with pytest.raises(SchemaError) as caught:
        load_frames_manifest(path)
    assert str(caught.value) == (
        f"{path}: not a frames manifest (kind 'labels'); give the frames.json `handover slice` wrote"
    )


def test_record_key():
    assert record("clip", 10).key == "clip/10"
    assert examples()["feature_store"].by_key().keys() == {"clip/0", "clip/10", "other/0"}


# --- the authors' legacy list layout ------------------------------------------------------------

SAMPLE_PERSON = [
    [100.0, 50.0, 0.9], [95.0, 45.0, 0.9], [105.0, 45.0, 0.9], [90.0, 48.0, 0.8], [110.0, 48.0, 0.8],
    [80.0, 100.0, 0.9], [120.0, 100.0, 0.9], [70.0, 150.0, 0.7], [130.0, 150.0, 0.7], [65.0, 200.0, 0.6],
    [135.0, 200.0, 0.6], [85.0, 200.0, 0.5], [115.0, 200.0, 0.5], [85.0, 250.0, 0.4], [115.0, 250.0, 0.4],
    [85.0, 295.0, 0.3], [115.0, 295.0, 0.3],
]  # fmt: skip
SMALL_PERSON = [
    [35.0, 20.0, 0.9], [33.0, 18.0, 0.9], [37.0, 18.0, 0.9], [31.0, 19.0, 0.9], [39.0, 19.0, 0.9],
    [25.0, 35.0, 0.9], [45.0, 35.0, 0.9], [20.0, 50.0, 0.9], [50.0, 50.0, 0.9], [18.0, 65.0, 0.9],
    [52.0, 65.0, 0.9], [28.0, 65.0, 0.9], [42.0, 65.0, 0.9], [28.0, 80.0, 0.9], [42.0, 80.0, 0.9],
    [28.0, 95.0, 0.9], [42.0, 95.0, 0.9],
]  # fmt: skip
BIG_BOX = [50.0, 20.0, 150.0, 300.0]


def pose(yaw, pitch, roll, box):
    return {"yaw": yaw, "pitch": pitch, "roll": roll, "box": box, "score": None}


# What each record of tests/data/legacy_sample.json must become, worked out by hand.
LEGACY_EXPECTED = {
    # predictions [y, p, r]; person scores a bare number; keypoints 17x3 for one person; face box alone, [x, y, w, h]
    "vid1/0": {
        "label": 1,
        "object_detection": {
            "pred_boxes": [[10.0, 10.0, 30.0, 30.0], [200.0, 200.0, 260.0, 280.0]],
            "scores": [0.8, 0.95],
            "labels": ["apple", "apple"],
            "selected": 1,  # 60x80 beats 20x20
        },
        "keypoint_detection": {
            "pred_boxes": [BIG_BOX],
            "scores": [0.99],
            "pred_keypoints": [SAMPLE_PERSON],
            "selected": 0,
        },
        "head_pose_estimation": {"predictions": [pose(-12.5, 3.25, 1.0, [90.0, 38.0, 110.0, 58.0])], "selected": 0},
    },
    # predictions [[y, p, r]]; object scores a bare number; two people, the second larger
    "vid1/10": {
        "label": 0,
        "object_detection": {
            "pred_boxes": [[5.0, 6.0, 25.0, 46.0]],
            "scores": [0.7],
            "labels": ["apple"],
            "selected": 0,
        },
        "keypoint_detection": {
            "pred_boxes": [[10.0, 10.0, 60.0, 100.0], BIG_BOX],
            "scores": [0.9, 0.8],
            "pred_keypoints": [SMALL_PERSON, SAMPLE_PERSON],
            "selected": 1,
        },
        "head_pose_estimation": {"predictions": [pose(20.0, -5.5, 0.5, [92.0, 40.0, 108.0, 56.0])], "selected": 0},
    },
    # two faces: the larger one is off the person's head, so the smaller one, on the head, is selected
    "vid1/20": {
        "label": 1,
        "object_detection": {
            "pred_boxes": [[0.0, 0.0, 50.0, 50.0]],
            "scores": [0.6],
            "labels": ["apple"],
            "selected": 0,
        },
        "keypoint_detection": {
            "pred_boxes": [BIG_BOX],
            "scores": [0.97],
            "pred_keypoints": [SAMPLE_PERSON],
            "selected": 0,
        },
        "head_pose_estimation": {
            "predictions": [
                pose(30.0, 1.0, 2.0, [200.0, 30.0, 260.0, 90.0]),
                pose(-40.0, 10.0, -3.0, [90.0, 38.0, 110.0, 58.0]),
            ],
            "selected": 1,
        },
    },
    # everything empty, object_detection as a bare []
    "vid2/0": {
        "label": 0,
        "object_detection": {"pred_boxes": [], "scores": [], "labels": [], "selected": None},
        "keypoint_detection": {"pred_boxes": [], "scores": [], "pred_keypoints": [], "selected": None},
        "head_pose_estimation": {"predictions": [], "selected": None},
    },
}


def test_legacy_sample_is_normalised_exactly():
    notices = []
    store = load_feature_store(LEGACY_SAMPLE, notices.append)
    assert notices == [f"{LEGACY_SAMPLE}: legacy list layout (authors' release), normalised on load: 4 frames"]
    assert [r.key for r in store.frames] == list(LEGACY_EXPECTED)
    for record_ in store.frames:
        data = record_.model_dump()
        expected = LEGACY_EXPECTED[record_.key]
        for field in ("label", "object_detection", "keypoint_detection", "head_pose_estimation"):
            assert data[field] == expected[field], (record_.key, field)
        assert (data["status"], data["file"], data["width"], data["time_s"]) == ("ok", None, None, None)
    assert store.meta.legacy_source == str(LEGACY_SAMPLE)
    assert store.meta.object_classes == ["apple"]
    assert store.meta.config == {"legacy": True, "object_class": "apple"}
    assert [i.path for i in store.meta.inputs] == [str(LEGACY_SAMPLE)]


def test_normalised_legacy_store_round_trips_as_a_current_store(tmp_path):
    store = load_feature_store(LEGACY_SAMPLE)
    path = tmp_path / "feats.json"
    atomic_write_json(path, store)
    notices = []
    assert load_feature_store(path, notices.append) == store
    assert notices == []


@pytest.mark.parametrize(
    "change,message",
    [
        (lambda items: items.append(3), "legacy item 4: expected an object, got int"),
        (lambda items: items[1].pop("frame"), "legacy item 1: field 'frame' is missing"),
        (
            lambda items: items[2]["head_pose_estimation"].update(predictions=[["a", 1, 2]]),
            "legacy item 2 (vid1/20): could not convert string to float: 'a'",
        ),
        (
            lambda items: items[0]["keypoint_detection"].update(scores=[0.9, 0.8]),
            "frame vid1/0: field 'frames.0.keypoint_detection': Value error, pred_boxes, scores and pred_keypoints "
            "must have one entry per person",
        ),
    ],
)
def test_legacy_errors_name_the_item(tmp_path, change, message):
    items = json.loads(LEGACY_SAMPLE.read_text())
    change(items)
    path = tmp_path / "legacy.json"
    path.write_text(json.dumps(items))
    with pytest.raises(SchemaError) as caught:
        load_feature_store(path)
    assert str(caught.value) == f"{path}: {message}"


def test_legacy_sample_reads_from_any_folder(tmp_path):
    copied = Path(shutil.copy(LEGACY_SAMPLE, tmp_path / "features.json"))
    assert len(load_feature_store(copied).frames) == 4


# --- time within a video ------------------------------------------------------------------------------------------


def _store_with(tmp_path, change) -> Path:
    data = json.loads(examples()["feature_store"].model_dump_json())
    change(data["frames"])
    path = tmp_path / "feats.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    "change,message",
    [
        (
            lambda frames: frames[0].update(time_s=1.0),
            "video clip: frame 10 at 0.3333333333 s is not after frame 0 at 1 s; times must increase with the frame "
            "number (re-extract the store)",
        ),
        (
            lambda frames: frames[1].update(time_s=0.0),
            "video clip: frame 10 at 0 s is not after frame 0 at 0 s; times must increase with the frame number "
            "(re-extract the store)",
        ),
        (
            lambda frames: frames[1].update(time_s=None),
            "video clip: frame 0 has a time_s, frame 10 none; a video's frames are all timed or none are (re-extract "
            "the store, or remove time_s from all its frames)",
        ),
        (
            lambda frames: frames[0].update(time_s=-0.5),
            "frame clip/0: field 'frames.0.time_s': Input should be greater than or equal to 0",
        ),
        (
            lambda frames: frames[1].update(time_s=1e300),
            "frame clip/10: field 'frames.1.time_s': Input should be less than or equal to 1000000000",
        ),
    ],
)
def test_times_that_do_not_increase_within_a_video_are_refused(tmp_path, change, message):
    path = _store_with(tmp_path, change)
    with pytest.raises(SchemaError) as caught:
        load_feature_store(path)
    assert str(caught.value) == f"{path}: {message}"


def test_a_video_out_of_frame_order_is_sorted_with_a_notice_in_its_own_places(tmp_path):
    # clip's two records swapped around other's: clip keeps places 0 and 2, in frame order
    path = _store_with(tmp_path, lambda frames: frames.__setitem__(slice(None), [frames[1], frames[2], frames[0]]))
    notices = []
    store = load_feature_store(path, notice=notices.append)
    assert [record.key for record in store.frames] == ["clip/0", "other/0", "clip/10"]
    assert notices == [
        f"{path}: frames out of frame order in 1 video (first clip); sorted by frame number, along which their "
        "times increase"
    ]


def test_a_failed_frame_without_a_time_does_not_make_a_timed_video_mixed(tmp_path):
    # extract records a truncated video's undecoded frames without a time
    failed = {"video_name": "clip", "frame": 20, "status": "error: video truncated: only its first 11 frames decode"}
    store = load_feature_store(_store_with(tmp_path, lambda frames: frames.append(failed)))
    assert [record.time_s for record in store.frames] == [0.0, 1 / 3, None, None]


@pytest.mark.parametrize(
    "change,message",
    [
        (
            lambda video: video["frames"].append({**video["frames"][0], "index": 20, "file": "clip/b.jpg"}),
            "video clip: frame 20 at 0.3336670003 s is not after frame 10 at 0.3336670003 s; times must increase "
            "with the frame number (give the frames.json `handover slice` wrote)",
        ),
        (
            lambda video: video.update(fps=-30.0),
            "field 'videos.0.fps': Input should be greater than or equal to 0.001",
        ),
        (
            lambda video: video.update(fps=1e6),
            "field 'videos.0.fps': Input should be less than or equal to 10000",
        ),
    ],
)
def test_a_manifest_whose_times_do_not_increase_or_whose_fps_is_out_of_bounds_is_refused(tmp_path, change, message):
    data = json.loads(examples()["frames_manifest"].model_dump_json())
    change(data["videos"][0])
    path = tmp_path / "frames.json"
    path.write_text(json.dumps(data))
    with pytest.raises(SchemaError) as caught:
        load_frames_manifest(path)
    assert str(caught.value) == f"{path}: {message}"


# --- NaN and infinities in stores and legacy files --------------------------------------------------------------------


DETECTIONS = ("object_detection", "keypoint_detection", "head_pose_estimation")


@pytest.fixture(scope="module")
def store_data() -> dict:
    return synthetic_store(1, 6, seed=0).model_dump(mode="json")


def _float_paths(value, path: tuple = ()) -> list[tuple]:
    """The path of every float leaf (the store's numbers: boxes, scores, keypoints, angles, times)."""
    if isinstance(value, dict):
        return [p for key, item in value.items() for p in _float_paths(item, (*path, key))]
    if isinstance(value, list):
        return [p for index, item in enumerate(value) for p in _float_paths(item, (*path, index))]
    return [path] if isinstance(value, float) else []


def _set(data, path: tuple, value) -> None:
    for step in path[:-1]:
        data = data[step]
    data[path[-1]] = value


def _loads_with(data: dict, path: tuple, value: float) -> str:
    changed = json.loads(json.dumps(data))
    _set(changed, path, value)
    with tempfile.TemporaryDirectory() as folder:
        feats = Path(folder) / "feats.json"
        feats.write_text(json.dumps(changed))  # json writes NaN / Infinity literals, as a hostile file would
        with pytest.raises(SchemaError) as caught:
            load_feature_store(feats)
        return str(caught.value).replace(str(feats), "FEATS")


@settings(max_examples=60, deadline=None)
@given(st.data(), NON_FINITE)
def test_any_non_finite_store_number_is_refused_naming_the_frame_and_field(store_data, data, value):
    paths = [("frames", *path) for i, frame in enumerate(store_data["frames"]) for path in _float_paths(frame, (i,))]
    path = data.draw(st.sampled_from(paths))
    record = store_data["frames"][path[1]]
    where = ".".join(map(str, path))
    assert _loads_with(store_data, path, value) == (
        f"FEATS: frame {record['video_name']}/{record['frame']}: field '{where}': Input should be a finite number"
    )


@settings(max_examples=30, deadline=None)
@given(st.data(), NON_FINITE)
def test_any_non_finite_number_of_a_legacy_file_is_refused_naming_the_frame(data, value):
    items = legacy_items(synthetic_store(1, 6, seed=0))
    paths = [
        (i, *p) for i, item in enumerate(items) for field in DETECTIONS for p in _float_paths(item[field], (field,))
    ]
    path = data.draw(st.sampled_from(paths))
    _set(items, path, value)
    with tempfile.TemporaryDirectory() as folder:
        legacy = Path(folder) / "legacy.json"
        legacy.write_text(json.dumps(items))
        with pytest.raises(SchemaError) as caught:
            load_feature_store(legacy)
    item = items[path[0]]
    message = str(caught.value)
    # The legacy layout is normalised first, so the field is the normalised one; a face box's x or y is in two
    # corners (x, x + w), so it counts twice.
    assert message.startswith(f"{legacy}: frame {item['video_name']}/{item['frame']}: field 'frames.{path[0]}.")
    assert message.split("': ", 1)[1] in (
        "Input should be a finite number",
        "Input should be a finite number (+1 more)",
    )


def test_train_on_a_store_with_one_nan_keypoint_is_one_line_and_writes_no_model(tmp_path, store_data):
    changed = json.loads(json.dumps(store_data))
    changed["frames"][2]["keypoint_detection"]["pred_keypoints"][0][9][0] = math.nan
    feats = tmp_path / "feats.json"
    feats.write_text(json.dumps(changed))
    result = Cli()("train", feats, "-o", tmp_path / "run", "--epochs", "2")
    assert result.exit_code == 1
    key = f"{changed['frames'][2]['video_name']}/{changed['frames'][2]['frame']}"
    assert result.stderr == (
        f"error: {feats}: frame {key}: field 'frames.2.keypoint_detection.pred_keypoints.0.9.0': "
        "Input should be a finite number\n"
    )
    assert not (tmp_path / "run" / "model.pt").exists()
