"""`--profile yolo` (MediaPipe BlazePose and the hand proxy) and `--profile yolo` (the YOLO modules through the
production loading path on stand-ins, their safe loading), head pose from face keypoints, and how stores, runs,
merge and predict keep profiles apart."""

from __future__ import annotations

import argparse
import importlib.util
import io
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import get_args

import cv2
import numpy as np
import pytest
import torch
from helpers import Cli, app_command
from hypothesis import given, settings
from hypothesis import strategies as st
from rich.console import Console
from standin_weights import YOLO_RELEASE_KEYS, calibrate_yolo, save_yolo, scene, yolo_available

from handover_cli import api, devices
from handover_cli.config import PROFILE_NAMES, PredictConfig
from handover_cli.console import Reporter
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.devices import CpuCapability
from handover_cli.errors import InputError
from handover_cli.learning.extra_features import REACH_NAMES
from handover_cli.learning.features import feature_matrix
from handover_cli.perception import build_modules, profiles, weights
from handover_cli.perception.keypoint_headpose import KeypointHeadPose, head_angles
from handover_cli.perception.mediapipe_body import HIDDEN, HandProxy, holding_side, person_from_landmarks
from handover_cli.perception.mediapipe_hands import hands_from_result
from handover_cli.perception.profiles import recorded_profile
from handover_cli.schemas import KeypointDetection, ModelInfo, load_feature_store
from handover_cli.session.classify import TrainedOn, load_model
from handover_cli.session.extract_options import perception_config, warn_perception
from handover_cli.stages.extract import ExtractConfig
from handover_cli.vocab import COCO_CATEGORIES

needs_yolo = pytest.mark.skipif(not yolo_available(), reason="the optional ultralytics package is not installed")
CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def calibrated_yolo(tmp_path_factory):
    """YOLO stand-ins (as the session's) calibrated on `scene()` at yolo's size: 2 apples and 2 people pass 0.5."""
    from standin_weights import write_standin_weights

    standin = write_standin_weights(tmp_path_factory.mktemp("yolo") / "torch_home")
    if "yolo11n" not in standin.files:
        pytest.skip("the optional ultralytics package is not installed")
    from handover_cli.perception.yolo import YOLO_CLASSES

    calibrate_yolo(standin.files["yolo11n"], "yolo11n", [scene()], YOLO_CLASSES.index("apple"), 2, 0.5, 512)
    calibrate_yolo(standin.files["yolo11n-pose"], "yolo11n-pose", [scene()], 0, 2, 0.5, 512)
    return standin


@pytest.fixture
def yolo_home(calibrated_yolo, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(calibrated_yolo.torch_home))
    return calibrated_yolo


def yolo_modules(**options):
    modules = build_modules(profile="yolo", object_score=0.5, person_score=0.5, face_prob=0.5, **options)
    for module in modules.values():
        module.load(CPU, "fp32")
    return modules


# --- the modules ---------------------------------------------------------------------------------


@needs_yolo
def test_calibrated_stand_ins_give_the_frame_its_people_objects_and_faces(yolo_home):
    modules = yolo_modules()
    image = scene()
    (objects,), (people,) = modules["object"]([image]), modules["keypoints"]([image])
    (faces,) = modules["headpose"].from_keypoints([people])
    assert (len(objects.pred_boxes), len(people.pred_boxes), len(faces)) == (2, 2, 2)
    assert set(objects.labels) == {"apple"}
    for box in objects.pred_boxes + people.pred_boxes:
        assert 0 <= box[0] <= box[2] <= 640 and 0 <= box[1] <= box[3] <= 480
    assert all(len(person) == 17 for person in people.pred_keypoints)


@needs_yolo
def test_a_batch_of_other_sizes_is_each_in_its_own_pixels(yolo_home):
    modules = yolo_modules()
    small = np.ascontiguousarray(scene()[::2, ::2])  # 320x240: scaled up to 512 inside
    together = modules["keypoints"]([scene(), small])
    alone = modules["keypoints"]([small])
    assert len(together) == 2
    for a, b in zip(together[1].pred_boxes, alone[0].pred_boxes, strict=True):
        assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < 0.5
        assert a[2] <= 320 and a[3] <= 240


@needs_yolo
def test_release_files_load_as_data_only(tmp_path, yolo_home):
    from handover_cli.perception.yolo import build_yolo, read_yolo_state

    model = build_yolo("yolo11n-pose", 1)
    good = tmp_path / "good.pt"
    save_yolo(model, good)
    state = read_yolo_state(good, "yolo11n-pose", model)
    assert state.keys() == model.state_dict().keys() and all(value.dtype == torch.float32 for value in state.values())
    hostile = tmp_path / "hostile.pt"
    torch.save({"model": model, "args": argparse.Namespace(imgsz=640)}, hostile)
    with pytest.raises(InputError) as err:
        read_yolo_state(hostile, "yolo11n-pose", model)
    assert str(err.value) == (
        f"{hostile}: not loaded: it names argparse.Namespace, which is not a class of the yolo11n-pose network (a "
        "weights file holds only those); fetch it again with `handover models fetch yolo11n-pose`"
    )
    with pytest.raises(InputError) as err:  # exact per architecture: the detector's classes are not the pose model's
        read_yolo_state(good, "yolo11n", build_yolo("yolo11n", 80))
    assert str(err.value).startswith(f"{good}: not loaded: it names ultralytics.nn.modules.head.Pose, which is not a")
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match=r"broken.pt: cannot be read as yolo11n-pose weights"):
        read_yolo_state(broken, "yolo11n-pose", model)


class _Calls:
    """Pickles as `function(*args)`: what a hostile file asks the unpickler to run."""

    def __init__(self, function, *args):
        self.function, self.args = function, args

    def __reduce__(self):
        return self.function, self.args


def hostile_realtime_home(tmp_path, payload) -> tuple[Path, Path]:
    """A TORCH_HOME whose yolo11n.pt pickles `payload(other.pt)`, beside a real-layout pose file, and other.pt: a
    full pickle that writes the marker when it is unpickled. Returns (the hostile yolo11n.pt, the marker)."""
    checkpoints = tmp_path / "torch_home" / "hub" / "checkpoints"
    checkpoints.mkdir(parents=True)
    from handover_cli.perception.yolo import build_yolo

    save_yolo(build_yolo("yolo11n-pose", 1), checkpoints / "yolo11n-pose.pt")
    marker = tmp_path / "code_ran"
    other = checkpoints / "other.pt"
    torch.save(_Calls(exec, f"open({str(marker)!r}, 'w').write('ran')"), other)
    torch.save(payload(other), checkpoints / "yolo11n.pt")
    return checkpoints / "yolo11n.pt", marker


def _autobackend(other: Path):
    from ultralytics.nn.autobackend import AutoBackend

    return _Calls(AutoBackend, str(other))


def _detection_model(other: Path):
    """DetectionModel is the architecture's own class, and its constructor evaluates the config's activation."""
    from ultralytics.nn.tasks import DetectionModel

    config = {"activation": f"torch.load({str(other)!r}, weights_only=False)", "nc": 80}
    config |= {"backbone": [[-1, 1, "Conv", [16, 3, 2]]], "head": []}
    return {**YOLO_RELEASE_KEYS, "model": _Calls(DetectionModel, config)}


def _extract_runs_nothing(cli, tmp_path, monkeypatch, payload):
    """`extract --profile yolo` over a hostile yolo11n.pt: the marker its payload would write is never written."""
    hostile, marker = hostile_realtime_home(tmp_path, payload)
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    result = cli("-q", "extract", frames_folder(tmp_path, 1), "-o", tmp_path / "o.json", "--profile", "yolo")
    assert not marker.exists()
    return hostile, result


@needs_yolo
def test_a_release_file_that_names_a_class_outside_the_network_runs_nothing(cli, tmp_path, monkeypatch):
    hostile, result = _extract_runs_nothing(cli, tmp_path, monkeypatch, _autobackend)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {hostile}: not loaded: it names ultralytics.nn.autobackend.AutoBackend, which is not a class of "
        "the yolo11n network (a weights file holds only those); fetch it again with `handover models fetch yolo11n`\n",
    )


@needs_yolo
def test_the_networks_own_classes_are_never_called_with_a_files_arguments(cli, tmp_path, monkeypatch):
    hostile, result = _extract_runs_nothing(cli, tmp_path, monkeypatch, _detection_model)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {hostile}: not yolo11n weights (expected an ultralytics checkpoint with a model); fetch it again "
        "with `handover models fetch yolo11n`\n",
    )


def test_without_ultralytics_one_line_says_how_to_install_it(monkeypatch):
    from handover_cli.perception import yolo

    def missing(name, *args, **kwargs):
        raise ImportError(f"No module named {name!r}")

    monkeypatch.delitem(sys.modules, "ultralytics.nn.tasks", raising=False)
    monkeypatch.setattr(yolo.importlib, "import_module", missing)
    with pytest.raises(InputError) as err:
        yolo.import_ultralytics()
    assert str(err.value) == (
        "--profile yolo needs the optional ultralytics package (AGPL-3.0), which is not installed (No module "
        "named 'ultralytics.nn.tasks'); run `pip install --no-deps ultralytics==8.4.190 pyyaml` "
        "(see docs/perception.md)"
    )


@needs_yolo
def test_importing_ultralytics_leaves_the_process_as_it_was():
    """It patches PIL.Image.open (a HEIF plugin pip-installed on an unknown image), torch.save, OpenCV's threads,
    print options and the environment at import: all put back."""
    check = (
        "import os, cv2, numpy as np, torch, PIL.Image as I\n"
        "before = (I.open, torch.save, cv2.getNumThreads(), np.get_printoptions()['linewidth'], dict(os.environ))\n"
        "from handover_cli.perception.yolo import import_ultralytics\n"
        "assert import_ultralytics().PoseModel\n"
        "after = (I.open, torch.save, cv2.getNumThreads(), np.get_printoptions()['linewidth'], dict(os.environ))\n"
        "assert before == after, [b == a for b, a in zip(before, after)]\n"
    )
    environment = {key: value for key, value in os.environ.items() if key not in ("YOLO_VERBOSE", "YOLO_OFFLINE")}
    result = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, env=environment)
    assert (result.returncode, result.stdout) == (0, ""), result.stderr


# --- head pose from the face keypoints -----------------------------------------------------------------


def person(nose, left_eye, right_eye, left_ear=None, right_ear=None, visible=5.0):
    points = [[*nose, visible], [*left_eye, visible], [*right_eye, visible]]
    points += [[*(ear or (0, 0)), visible if ear else -5.0] for ear in (left_ear, right_ear)]
    return points + [[0.0, 0.0, -5.0]] * 12


def test_a_frontal_face_looks_straight_ahead():
    # The person's left eye is on the picture's right; the nose 0.6 eye distances below the eyes.
    yaw, pitch, roll, score = head_angles(person((100, 112), (110, 100), (90, 100), (125, 102), (75, 102)), 0.5)
    assert (round(yaw, 6), round(pitch, 6), round(roll, 6)) == (0, 0, 0)
    assert score == pytest.approx(1 / (1 + math.exp(-5)))


def test_turning_tilting_and_nodding_move_their_own_angle():
    turned = head_angles(person((115, 106), (110, 100), (90, 100), (125, 102), (75, 102)), 0.5)
    assert turned[0] == pytest.approx(math.degrees(math.asin(0.6)))  # nose at 80 % of the way between the ears
    tilted = head_angles(person((100, 106), (110, 110), (90, 100)), 0.5)
    assert tilted[2] == pytest.approx(math.degrees(math.atan2(10, 20)))
    down = head_angles(person((100, 118), (110, 100), (90, 100)), 0.5)  # the nose lower than a frontal face's
    up = head_angles(person((100, 106), (110, 100), (90, 100)), 0.5)
    assert down[1] == pytest.approx(-math.degrees(math.atan(0.5))) == -up[1]


def test_no_face_without_a_visible_nose_and_eyes():
    hidden_nose = person((100, 106), (110, 100), (90, 100))
    hidden_nose[0][2] = -3.0
    assert head_angles(hidden_nose, 0.5) is None
    assert head_angles(person((100, 106), (100, 100), (100, 100)), 0.5) is None  # eyes in one place
    people = KeypointDetection(pred_boxes=[[0, 0, 200, 300]], scores=[0.9], pred_keypoints=[hidden_nose])
    assert KeypointHeadPose(0.5).from_keypoints([people, KeypointDetection()]) == [[], []]


coordinate = st.floats(-1e4, 1e4, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(coordinate, coordinate, st.floats(-50, 50)), min_size=17, max_size=17))
def test_angles_are_finite_and_bounded_for_any_keypoints(points):
    found = head_angles([list(point) for point in points], 0.5)
    if found is not None:
        yaw, pitch, roll, score = found
        assert all(math.isfinite(value) for value in found)
        assert abs(yaw) <= 90 and abs(pitch) <= 90 and abs(roll) <= 180 and 0.5 <= score <= 1


# --- the profile through extract, merge, train and predict ------------------------------------------


def frames_folder(tmp_path, count=2):
    from PIL import Image

    folder = tmp_path / "frames" / "clip"
    folder.mkdir(parents=True)
    for i in range(count):
        Image.fromarray(scene(shift=4 * i)).save(folder / f"clip_{i:06d}.png")
    return tmp_path / "frames"


@needs_yolo
def test_extract_yolo_records_its_profile_and_models(cli, tmp_path, yolo_home):
    frames = frames_folder(tmp_path)
    result = cli("-q", "extract", frames, "-o", tmp_path / "rt.json", "--profile", "yolo", "--precision", "fp32")
    assert result.exit_code == 0, result.stderr
    store = load_feature_store(tmp_path / "rt.json")
    assert store.meta.config["profile"] == "yolo"
    assert store.meta.config["object_score"] == store.meta.config["person_score"] == 0.5
    assert [(m.role, m.name) for m in store.meta.models] == [
        ("object", "yolo11n"),
        ("keypoints", "yolo11n-pose"),
        ("headpose", "keypoint-geometry"),
    ]
    record = store.frames[0]
    assert len(record.keypoint_detection.pred_boxes) == 2 and len(record.head_pose_estimation.predictions) == 2
    assert record.head_pose_estimation.selected is not None


def test_extract_yolo_without_its_weights_names_them(cli, tmp_path):
    result = cli("extract", frames_folder(tmp_path, 1), "-o", tmp_path / "rt.json", "--profile", "yolo")
    assert result.exit_code == 3
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    folder = weights.checkpoints_dir()
    assert lines == [
        f"error: yolo11n.pt (yolo11n) is missing: copy it to {folder / 'yolo11n.pt'}, or run `handover models fetch "
        "yolo11n` on a machine with network",
        f"error: yolo11n-pose.pt (yolo11n-pose) is missing: copy it to {folder / 'yolo11n-pose.pt'}, or run "
        "`handover models fetch yolo11n-pose` on a machine with network",
    ]


@pytest.mark.parametrize(
    "option,line",
    [
        (
            ("--detector-weights", "ft.pt"),
            "error: --detector-weights: not with --profile yolo (a fine-tuned Faster R-CNN; --profile yolo "
            "runs yolo11n)\n",
        ),
        (
            ("--headpose-weights", "h.pkl"),
            "error: --headpose-weights: not with --profile yolo (Hopenet's; --profile yolo reads head pose "
            "off the face keypoints)\n",
        ),
        (
            ("--min-size", "320"),
            "error: --min-size: not with --profile yolo (--profile yolo letterboxes each frame to "
            "--max-size (its longer side); leave --min-size out)\n",
        ),
        (("--detector", "mobilenet"), "error: --detector mobilenet: not with --profile yolo (it runs yolo11n)\n"),
    ],
)
def test_options_yolo_does_not_take_are_one_line(cli, tmp_path, option, line):
    result = cli("extract", tmp_path, "-o", tmp_path / "rt.json", "--profile", "yolo", *option)
    assert (result.exit_code, result.stderr) == (1, line)


def test_a_profile_is_named_once_and_refused_in_the_same_words_everywhere(cli, tmp_path):
    # ExtractConfig's type holds the names; the profiles' values, --profile's help and the one check read them
    assert tuple(profiles.PROFILES) == PROFILE_NAMES == get_args(ExtractConfig.model_fields["profile"].annotation)
    commands = app_command().commands
    for command in (commands["extract"], commands["predict"], commands["models"].commands["fetch"]):
        assert [p.metavar for p in command.params if p.name == "profile"] == ["accurate|fast|realtime|yolo"]
    line = "error: --profile turbo: unknown profile; choose one of accurate, fast, realtime, yolo\n"
    store = tmp_path / "feats.json"
    for args in (("models", "fetch", "--profile", "turbo"), ("extract", tmp_path, "-o", store, "--profile", "turbo")):
        result = cli(*args)
        assert (result.exit_code, result.stderr) == (1, line), args
    assert not store.exists()


def test_profiles_fill_only_the_options_not_given():
    options = {"detector": "resnet50", "min_size": None, "max_size": 640}
    fast = profiles.profile_options("fast", options, given={"max_size"})
    assert fast == {"detector": "mobilenet", "min_size": 320, "max_size": 640, "profile": "fast"}
    assert profiles.profile_options("accurate", options, given=set()) == {**options, "profile": "accurate"}
    with pytest.raises(InputError):
        profiles.profile_options("turbo", options, given=set())


def profiled_store(path, profile: str | None, seed=0):
    store = synthetic_store(4, 12, seed=seed)
    if profile is not None:
        store.meta.config["profile"] = profile
    return write_store(store, path)


def test_merge_refuses_stores_of_two_profiles(cli, tmp_path):
    a = profiled_store(tmp_path / "a.json", None)
    b = profiled_store(tmp_path / "b.json", "yolo", seed=1)
    result = cli("merge", a, b, "-o", tmp_path / "all.json")
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {b}: made with another perception profile (yolo vs accurate) than {a}; "
        "merge only the parts of one run\n"
    )


def test_predict_warns_once_when_detections_of_another_profile_meet_the_model(cli, tmp_path):
    trained = profiled_store(tmp_path / "accurate.json", None)
    assert cli("-q", "train", trained, "-o", tmp_path / "run", "--method", "logreg").exit_code == 0
    recorded = json.loads((tmp_path / "run" / "config.json").read_text())["meta"]["config"]
    assert recorded["profile"] == "accurate" and recorded["perception_models"] == []
    other = profiled_store(tmp_path / "rt.json", "yolo", seed=1)
    result = cli("predict", other, "--model", tmp_path / "run", "-o", tmp_path / "p.jsonl")
    assert result.exit_code == 0
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert warnings == [
        f"warning: the model was trained on --profile accurate detections and {other} holds --profile yolo "
        "ones; predictions may be unreliable (extract it with --profile accurate, or train on a store extracted "
        "with --profile yolo)"
    ]
    same = cli("predict", trained, "--model", tmp_path / "run", "-o", tmp_path / "q.jsonl")
    assert "warning:" not in same.stderr


def test_pixels_are_perceived_as_the_models_training_store_was_where_no_option_says_otherwise():
    trained = TrainedOn(["cup"], "realtime", {"objects": "mobilenet", "hands": True})
    unsaid = perception_config(PredictConfig(model=Path("run")), trained)
    assert unsaid == api.resolved(
        ExtractConfig(profile="realtime", objects="mobilenet", hands=True, object_classes=["cup"])
    )
    given = PredictConfig(model=Path("run"), extract=ExtractConfig(profile="accurate", object_classes=["apple"]))
    assert perception_config(given, trained) == api.resolved(
        ExtractConfig(profile="accurate", object_classes=["apple"])
    )
    # a model with no record of its store (fitted in this process): the default profile's
    assert perception_config(PredictConfig(model=None), TrainedOn()) == api.resolved(ExtractConfig())


def test_the_profile_warning_for_frames_this_run_extracts_reads_as_a_sentence():
    said = io.StringIO()
    config, trained = (
        PredictConfig(model=Path("run"), extract=ExtractConfig(profile="realtime")),
        TrainedOn(profile="accurate"),
    )
    warn_perception(perception_config(config, trained), trained, Reporter(console=Console(file=said, width=500)))
    assert said.getvalue() == (
        "warning: the model was trained on --profile accurate detections and this run extracts --profile realtime "
        "ones; predictions may be unreliable (predict with --profile accurate, or train on a store extracted with "
        "--profile realtime)\n"
    )


# --- what --precision auto says about the CPU ----------------------------------------------------------


@pytest.mark.parametrize(
    "cpu,line",
    [
        (CpuCapability("x86_64", "AVX512", True, ("AMX-BF16", "AVX512-BF16")), "AVX512 with AMX-BF16, AVX512-BF16"),
        (CpuCapability("x86_64", "AVX2", False), "AVX2 (no native bf16)"),
        (CpuCapability("x86_64", "AVX512", True, ("AVX512-BF16",)), "AVX512 with AVX512-BF16"),
        (
            CpuCapability("x86_64", "AVX512", False, ("AMX-BF16", "AVX512-BF16"), ("ONEDNN_MAX_CPU_ISA=AVX2",)),
            "AVX512 (limited by ONEDNN_MAX_CPU_ISA=AVX2; the hardware has AMX-BF16, AVX512-BF16)",
        ),
    ],
)
def test_the_cpu_line_says_what_torch_uses(cpu, line):
    assert cpu.line() == line


def test_the_cpu_line_names_the_caps_set_in_the_environment(monkeypatch):
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx2")
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    cpu = devices.cpu_capability.__wrapped__()
    assert not cpu.native_bf16
    assert "limited by ATEN_CPU_CAPABILITY=avx2, ONEDNN_MAX_CPU_ISA=AVX2" in cpu.line()


# --- models fetch, resuming ------------------------------------------------------------------------------


def test_models_fetch_picks_a_profiles_models(monkeypatch, tmp_path):
    from handover_cli.perception import catalog

    fetched = []
    monkeypatch.setattr(catalog.weights, "fetch", lambda name, url, hopenet_path, **kwargs: fetched.append(name))
    catalog.fetch_models(profile="yolo")
    assert fetched == ["yolo11n", "yolo11n-pose"]
    fetched.clear()
    catalog.fetch_models()
    assert fetched == [
        "fasterrcnn_resnet50_fpn_v2",
        "fasterrcnn_mobilenet_v3_large_fpn",
        "keypointrcnn_resnet50_fpn",
        "hopenet",
    ]
    with pytest.raises(InputError, match="--profile: names its models; give either model names or --profile"):
        catalog.fetch_models(["yolo11n"], profile="yolo")


def test_an_interrupted_run_from_before_profiles_resumes_as_accurate(tmp_path):
    """... and one from before --objects and --hands as without them."""
    from handover_cli.console import QUIET
    from handover_cli.io.store import Sidecar
    from handover_cli.stages.extract.resume import SIDECAR_KIND, SIDECAR_VERSION, open_sidecar, sidecar_path

    settings = ExtractConfig().model_dump(mode="json", exclude={"batch_size", "workers"})
    old = {key: value for key, value in settings.items() if key not in ("profile", "objects", "hands")}
    record = {"video_name": "clip", "frame": 0, "width": 4, "height": 4, "sha256": "ab"}
    Sidecar(sidecar_path(tmp_path / "feats.json")).append(
        [{"kind": SIDECAR_KIND, "version": SIDECAR_VERSION, "settings": old}, {"record": record}]
    )
    _, done = open_sidecar(tmp_path / "feats.json", settings, False, QUIET)
    assert list(done) == [("clip/0", "ab")]
    with pytest.raises(InputError, match=r"\(profile: 'accurate' -> 'yolo'\)"):
        open_sidecar(tmp_path / "feats.json", {**settings, "profile": "yolo"}, False, QUIET)


def test_models_fetch_of_a_yolo_file_without_network_is_one_line(cli):
    result = cli("models", "fetch", "yolo11n")
    assert result.exit_code == 1
    url = "https://github.com/ultralytics/assets/releases/download/v8.3.0/yolo11n.pt"
    path = weights.checkpoints_dir() / "yolo11n.pt"
    assert [line for line in result.stderr.splitlines() if line.startswith("error:")] == [
        f"error: cannot download yolo11n from {url} (a test tried to download {url}); check the network, "
        f"or copy yolo11n.pt to {path} by hand"
    ]


def test_openmp_threads_wait_passively_unless_told_otherwise():
    """Spinning threads stall beside any other busy process; handover_cli sets the default before torch loads."""
    check = "import os, handover_cli; print(os.environ['OMP_WAIT_POLICY'])"
    environment = {key: value for key, value in os.environ.items() if key != "OMP_WAIT_POLICY"}
    run = [sys.executable, "-c", check]
    assert subprocess.run(run, capture_output=True, text=True, env=environment).stdout == "PASSIVE\n"
    chosen = {**environment, "OMP_WAIT_POLICY": "ACTIVE"}
    assert subprocess.run(run, capture_output=True, text=True, env=chosen).stdout == "ACTIVE\n"


# --- realtime: MediaPipe BlazePose and the hand proxy ------------------------------------------------------

needs_mediapipe = pytest.mark.skipif(
    importlib.util.find_spec("mediapipe") is None, reason="mediapipe is not installed (`make install` installs it)"
)


def landmarks(visible=0.9, **moved):
    """33 BlazePose landmarks in normalised coordinates: every one at (0.5, 0.5) but those `moved` (index: (x, y))."""
    marks = [SimpleNamespace(x=0.5, y=0.5, z=0.0, visibility=visible) for _ in range(33)]
    for index, (x, y) in moved.items():
        marks[int(index[1:])] = SimpleNamespace(x=x, y=y, z=-0.1 * int(index[1:]), visibility=visible)
    return marks


def test_blazepose_becomes_the_stores_coco_keypoints_in_pixels():
    marks = landmarks(m2=(0.6, 0.2), m5=(0.4, 0.2), m16=(1.2, 0.5))
    marks[28].visibility = 0.1  # below the floor
    person = person_from_landmarks(marks, marks, 200, 100)
    points = person.pred_keypoints[0]
    assert points[1][:2] == [120.0, 20.0] and points[2][:2] == [80.0, 20.0]  # COCO left eye is BlazePose's 2
    assert points[1][2] == pytest.approx(math.log(0.9 / 0.1))
    assert points[10][2] == points[16][2] == HIDDEN  # the right wrist is outside the image; the right ankle unseen
    assert person.pred_boxes == [[80.0, 20.0, 120.0, 50.0]]  # around the visible points only
    assert person.world_keypoints[0][1] == [0.6, 0.2, -0.2]
    assert person.hand_points[0][4][:2] == [240.0, 50.0] and len(person.hand_points[0]) == 8


def reaching(right_wrist, left_wrist=(100.0, 120.0), world=True):
    points = [[100.0, 100.0, 5.0]] * 17
    points[5], points[6] = [120.0, 50.0, 5.0], [80.0, 50.0, 5.0]
    points[9], points[10] = [*left_wrist, 5.0], [*right_wrist, 5.0]
    hands = [[*left_wrist, 5.0]] * 4 + [
        [right_wrist[0], right_wrist[1], 5.0],
        [right_wrist[0] + 10, right_wrist[1], 5.0],
    ]
    hands += [[right_wrist[0], right_wrist[1] + 10, 5.0]] * 2
    metres = [[x / 100, y / 100, 0.0] for x, y, _ in points] if world else []
    return KeypointDetection(
        pred_boxes=[[0, 0, 200, 200]],
        scores=[0.9],
        pred_keypoints=[points],
        world_keypoints=[metres] if world else [],
        hand_points=[hands],
    )


@pytest.mark.parametrize("world", [True, False])
def test_the_hand_proxy_is_around_the_hand_held_highest_above_its_elbow(world):
    (objects,) = HandProxy(0.5).from_keypoints([reaching((10.0, 60.0), world=world)])
    assert objects.labels == ["hand"] and objects.scores == [pytest.approx(1 / (1 + math.exp(-5)))]
    assert objects.pred_boxes == [[5.0, 55.0, 25.0, 75.0]]  # a square twice the hand points' extent
    hidden = reaching((10.0, 60.0))
    hidden.pred_keypoints[0][10][2] = hidden.pred_keypoints[0][9][2] = HIDDEN
    assert HandProxy(0.5).from_keypoints([hidden, KeypointDetection()])[0].pred_boxes == []


def test_a_hidden_wrist_does_not_hold_and_a_hand_out_further_but_lower_does_not_either():
    """The left wrist is far out to the side but below its elbow (resting); the right is raised: the right holds."""
    detection = reaching((100.0, 90.0), left_wrist=(190.0, 110.0))
    points, world = detection.pred_keypoints[0], detection.world_keypoints[0]
    assert holding_side(points, world) == holding_side(points, None) == 1
    points[10][2] = HIDDEN
    assert holding_side(points, world) == 0
    points[9][2] = HIDDEN
    assert holding_side(points, world) is None


def test_a_store_of_realtime_from_before_mediapipe_is_yolos():
    assert recorded_profile({"profile": "realtime"}, ["yolo11n", "yolo11n-pose", "keypoint-geometry"]) == "yolo"
    assert recorded_profile({"profile": "realtime"}, ["hand-proxy", "blazepose-full"]) == "realtime"
    assert recorded_profile({}, ["fasterrcnn_resnet50_fpn_v2"]) == "accurate"


def test_a_model_trained_on_old_realtime_stores_is_a_yolo_model(cli, tmp_path):
    store = synthetic_store(4, 12, seed=0)
    store.meta.config["profile"] = "realtime"
    store.meta.models = [ModelInfo(role="object", name="yolo11n", weights="file")]
    old = write_store(store, tmp_path / "old.json")
    assert cli("-q", "train", old, "-o", tmp_path / "run", "--method", "logreg").exit_code == 0
    assert json.loads((tmp_path / "run" / "config.json").read_text())["meta"]["config"]["profile"] == "yolo"
    same = cli("predict", old, "--model", tmp_path / "run", "-o", tmp_path / "p.jsonl")
    assert same.exit_code == 0 and "warning:" not in same.stderr


def test_old_stores_still_read_and_new_ones_carry_their_version(tmp_path):
    store = synthetic_store(2, 3, seed=0)
    old = json.loads(store.model_dump_json())
    old["schema_version"] = 1
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert load_feature_store(tmp_path / "old.json").frames[0].keypoint_detection.world_keypoints == []
    assert json.loads(store.model_dump_json())["schema_version"] == 3


def test_without_mediapipe_realtime_says_how_to_install_it(cli, tmp_path, monkeypatch):
    from handover_cli.perception import mediapipe_body

    monkeypatch.setattr(mediapipe_body.importlib.util, "find_spec", lambda name: None)
    result = cli("extract", frames_folder(tmp_path, 1), "-o", tmp_path / "rt.json", "--profile", "realtime")
    assert (result.exit_code, result.stderr) == (
        3,
        "error: mediapipe (BlazePose, its models inside the wheel) is not installed: run `pip install --no-deps "
        "mediapipe==0.10.21 'handover-cli[mediapipe]'`\n",
    )


@pytest.mark.parametrize(
    "option,line",
    [
        (
            ("--max-size", "640"),
            "error: --max-size: not with --profile realtime (BlazePose scales each frame itself; leave --max-size "
            "out)\n",
        ),
        (
            ("--detector", "mobilenet"),
            "error: --detector mobilenet: not with --profile realtime (it runs the hand proxy, or the detector "
            "--objects names)\n",
        ),
        (
            ("--objects", "yolo11n", "--min-size", "320"),
            "error: --min-size: not with --profile realtime (BlazePose scales each frame itself; leave --min-size "
            "out)\n",
        ),
        (
            ("--objects", "ssd"),
            "error: --objects 'ssd': must be 'hand', 'resnet50', 'mobilenet' or 'yolo11n'\n",
        ),
    ],
)
def test_options_realtime_does_not_take_are_one_line(cli, tmp_path, option, line):
    result = cli("extract", tmp_path, "-o", tmp_path / "rt.json", "--profile", "realtime", *option)
    assert (result.exit_code, result.stderr) == (1, line)


def test_objects_is_realtimes_option():
    result = Cli()("extract", ".", "-o", "x.json", "--objects", "mobilenet")
    assert (result.exit_code, result.stderr) == (
        1,
        "error: --objects mobilenet: only with --profile realtime (--profile accurate runs its own detector; choose "
        "it with --detector or --profile)\n",
    )


@needs_mediapipe
def test_realtime_takes_its_objects_from_a_torchvision_detector(cli, tmp_path, standin_torch_home):
    """BlazePose's body with MobileNet Faster R-CNN's objects (stand-in weights), at the detector's own sizes."""
    out = tmp_path / "rt.json"
    options = ("--profile", "realtime", "--objects", "mobilenet", "--max-size", "512", "--object-score", "0")
    options += ("--object-classes", "any")
    result = cli("-q", "extract", frames_folder(tmp_path, 1), "-o", out, *options)
    assert result.exit_code == 0, result.stderr
    store = load_feature_store(out)
    assert (store.meta.config["objects"], store.meta.config["max_size"]) == ("mobilenet", 512)
    assert [(m.role, m.name) for m in store.meta.models] == [
        ("object", "fasterrcnn_mobilenet_v3_large_fpn"),
        ("keypoints", "blazepose-full"),
        ("headpose", "keypoint-geometry"),
    ]
    objects = store.frames[0].object_detection
    assert objects.labels and set(objects.labels) <= set(COCO_CATEGORIES) - {"person"}
    assert recorded_profile(store.meta.config, [m.name for m in store.meta.models]) == "realtime"


@needs_mediapipe
@needs_yolo
def test_realtime_takes_its_objects_from_yolo(cli, tmp_path, yolo_home):
    out = tmp_path / "rt.json"
    options = ("--profile", "realtime", "--objects", "yolo11n")
    result = cli("-q", "extract", frames_folder(tmp_path, 1), "-o", out, *options)
    assert result.exit_code == 0, result.stderr
    store = load_feature_store(out)
    assert [m.name for m in store.meta.models] == ["yolo11n", "blazepose-full", "keypoint-geometry"]
    assert store.frames[0].object_detection.labels == ["apple", "apple"]  # the stand-in's calibration on scene()
    assert recorded_profile(store.meta.config, [m.name for m in store.meta.models]) == "realtime"


# Real BlazePose (its models are inside the mediapipe wheel): what a person can check on real people.
MTCNN_EYES_NOSE = [(246.8, 103.7), (205.0, 101.7), (224.7, 129.0)]  # left eye, right eye, nose (fixtures README)


@needs_mediapipe
def test_blazepose_finds_the_astronauts_face_where_mtcnn_does(cli, astronaut_path, tmp_path, capfd):
    """... and -q means a silent stderr: MediaPipe's C++ logging, which writes to file descriptor 2, included."""
    frames = tmp_path / "frames" / "astronaut"
    frames.mkdir(parents=True)
    shutil.copy(astronaut_path, frames / "astronaut_000000.png")
    capfd.readouterr()
    result = cli("-q", "extract", tmp_path / "frames", "-o", tmp_path / "rt.json", "--profile", "realtime")
    assert (result.exit_code, result.stderr, capfd.readouterr().err) == (0, "", "")
    record = load_feature_store(tmp_path / "rt.json").frames[0]
    people = record.keypoint_detection
    assert len(people.pred_boxes) == 1 and record.head_pose_estimation.selected == 0
    points = people.pred_keypoints[0]
    found = [points[1][:2], points[2][:2], points[0][:2]]
    # BlazePose's eye points sit in the eyes' middle, MTCNN's a little higher: within 10 px (1/9 of the face)
    assert [math.dist(a, b) < 10 for a, b in zip(found, MTCNN_EYES_NOSE, strict=True)] == [True] * 3
    assert math.dist(found[1], MTCNN_EYES_NOSE[1]) < 3 and math.dist(found[2], MTCNN_EYES_NOSE[2]) < 3
    assert points[9][2] == points[10][2] == HIDDEN  # the hands are below the picture
    assert record.object_detection.pred_boxes == []


@pytest.fixture(scope="module")
def corsmal_stores(corsmal_dir, tmp_path_factory):
    """Both views through `extract --profile realtime`, every second frame."""
    if importlib.util.find_spec("mediapipe") is None:
        pytest.skip("mediapipe is not installed (`make install` installs it)")

    out = tmp_path_factory.mktemp("corsmal")
    stores = {}
    for view in ("c1", "c2"):
        video = corsmal_dir / f"s0_fi0_fu0_b0_l0_{view}.mp4"
        result = Cli()("-q", "extract", video, "-o", out / f"{view}.json", "--profile", "realtime", "--every", "2")
        assert result.exit_code == 0, result.stderr
        stores[view] = load_feature_store(out / f"{view}.json")
    return stores


@needs_mediapipe
@pytest.mark.parametrize("view", ["c1", "c2"])
def test_the_person_of_the_real_handover_is_found_in_its_frames(corsmal_stores, view):
    frames = corsmal_stores[view].frames
    assert len(frames) == 39
    assert sum(record.keypoint_detection.selected is not None for record in frames) >= 0.95 * len(frames)


@needs_mediapipe
def test_the_right_wrist_moves_out_after_the_annotated_start(corsmal_stores):
    """The fixtures README: in c1 the right wrist, in shoulder widths from the shoulders' midpoint, stays near 0
    over frames 40-56 and moves out (to about +0.3) by frame 76."""
    out = {}
    for record in corsmal_stores["c1"].frames:
        points = record.keypoint_detection.pred_keypoints[record.keypoint_detection.selected]
        shoulders = abs(points[5][0] - points[6][0])
        out[record.frame] = (points[10][0] - (points[5][0] + points[6][0]) / 2) / shoulders
    assert max(abs(out[frame]) for frame in range(40, 57, 2)) < 0.1
    assert out[76] > 0.2 and out[76] - out[56] > 0.2


@needs_mediapipe
@pytest.mark.parametrize("view", ["c1", "c2"])
def test_the_hand_proxy_is_the_offering_right_hand_from_the_annotated_start(corsmal_stores, view):
    """The annotation (`corsmal/handover_start.csv`) names the right hand, holding the cup out; in c1 the left
    rests on the table further from the shoulders. From frame 56 on, the proxy's box holds the right wrist."""
    inside = []
    for record in corsmal_stores[view].frames[28:]:  # frames 56, 58, ..., 76
        objects, people = record.object_detection, record.keypoint_detection
        x, y, _ = people.pred_keypoints[people.selected][10]
        box = objects.pred_boxes[objects.selected]
        inside.append(box[0] <= x <= box[2] and box[1] <= y <= box[3])
    assert inside == [True] * 11


def test_mediapipes_mirrored_handedness_is_the_subjects_side_in_pixels():
    marks = SimpleNamespace(landmark=[SimpleNamespace(x=0.5, y=0.25, z=-0.1)] * 21)
    label = SimpleNamespace(classification=[SimpleNamespace(label="Left", score=0.9)])
    found = SimpleNamespace(multi_hand_landmarks=[marks], multi_handedness=[label])
    (hand,) = hands_from_result(found, 200, 100)
    assert (hand.side, hand.score, hand.landmarks[0]) == ("right", 0.9, [100.0, 25.0, -20.0])
    assert hands_from_result(SimpleNamespace(multi_hand_landmarks=None, multi_handedness=None), 200, 100) == []


def test_hands_are_realtimes_option():
    result = Cli()("extract", ".", "-o", "x.json", "--hands", "--profile", "fast")
    assert (result.exit_code, result.stderr) == (
        1,
        "error: --hands: only with --profile realtime (MediaPipe Hands; this is --profile fast)\n",
    )


@needs_mediapipe
def test_the_hands_21_landmarks_find_the_offering_right_hand(corsmal_dir, tmp_path, capfd):
    """CORSMAL c1 from the annotated start: one hand, the subject's right, its wrist landmark where BlazePose's
    right wrist is (within 30 px of a 1280x720 frame; about 17 px apart at most there)."""
    video, out = corsmal_dir / "s0_fi0_fu0_b0_l0_c1.mp4", tmp_path / "hands.json"
    capfd.readouterr()
    result = Cli()(
        "-q", "extract", video, "-o", out, "--profile", "realtime", "--hands", "--every", "4", "--start", "1.85"
    )
    assert (result.exit_code, result.stderr, capfd.readouterr().err) == (0, "", "")
    store = load_feature_store(out)
    assert [m.name for m in store.meta.models] == [
        "hand-proxy",
        "blazepose-full",
        "hand-landmark-lite",
        "keypoint-geometry",
    ]
    assert [record.frame for record in store.frames] == list(range(56, 77, 4))
    for record in store.frames:
        people = record.keypoint_detection
        (hand,) = people.hands
        assert hand.side == "right" and hand.score > 0.9 and len(hand.landmarks) == 21
        assert math.dist(hand.landmarks[0][:2], people.pred_keypoints[people.selected][10][:2]) < 30


# --- realtime stores' extras and settings in train, eval and predict ----------------------------------------


def realtime_store(path, seed=0, objects=None, hands=False):
    """A synthetic store as --profile realtime records one: its settings, BlazePose, and world keypoints and
    hand points for every person (the arms' depth and the hands from the 2-D keypoints)."""
    store = synthetic_store(4, 12, seed=seed)
    store.meta.config.update(profile="realtime", objects=objects, hands=hands)
    store.meta.models = [ModelInfo(role="keypoints", name="blazepose-full", weights="mediapipe-0.10.21")]
    for index, record in enumerate(store.frames):
        people = record.keypoint_detection
        world = [[[x / 500, y / 500, -x / 1000] for x, y, _ in person] for person in people.pred_keypoints]
        hands = [[person[i] for i in (9, 9, 9, 9, 10, 10, 10, 10)] for person in people.pred_keypoints]
        update = {"world_keypoints": world, "hand_points": hands}
        store.frames[index] = record.model_copy(update={"keypoint_detection": people.model_copy(update=update)})
    return write_store(store, path)


def refusal(store, representation: str, field: str, extra: str) -> str:
    return (
        f"error: {store}: representation {representation} reads keypoint_detection.{field}, which none of its "
        f"frames holds; re-extract it with `handover extract --profile realtime`, or leave out +{extra}\n"
    )


@pytest.mark.parametrize("command", ["train", "eval"])
def test_a_representation_with_extras_refuses_a_store_without_their_field(cli, tmp_path, command):
    old = profiled_store(tmp_path / "old.json", None)
    result = cli(command, old, "-o", tmp_path / "run", "-r", "relative+hands", "--method", "logreg")
    assert (result.exit_code, result.stderr) == (1, refusal(old, "relative+hands", "hand_points", "hands"))
    assert not (tmp_path / "run" / "model.pt").exists()


def test_a_model_with_extras_trains_on_a_realtime_store_and_refuses_an_old_one_in_predict(cli, tmp_path):
    store = realtime_store(tmp_path / "rt.json")
    result = cli("-q", "train", store, "-o", tmp_path / "run", "-r", "relative+reach", "--method", "logreg")
    assert result.exit_code == 0, result.stderr
    recorded = json.loads((tmp_path / "run" / "config.json").read_text())["meta"]["config"]
    assert (recorded["objects"], recorded["hands"]) == ("hand", False)
    assert cli("predict", store, "--model", tmp_path / "run", "-o", tmp_path / "p.jsonl").exit_code == 0
    old = profiled_store(tmp_path / "old.json", "realtime", seed=1)
    result = cli("predict", old, "--model", tmp_path / "run", "-o", tmp_path / "q.jsonl")
    assert result.exit_code == 1
    assert result.stderr.splitlines()[-1] + "\n" == refusal(old, "relative+reach", "world_keypoints", "reach")


def test_predict_warns_once_per_realtime_setting_the_model_was_not_trained_with(cli, tmp_path):
    trained = realtime_store(tmp_path / "hand.json", hands=True)
    assert cli("-q", "train", trained, "-o", tmp_path / "run", "--method", "logreg").exit_code == 0
    other = realtime_store(tmp_path / "detector.json", seed=1, objects="mobilenet")
    result = cli("predict", other, "--model", tmp_path / "run", "-o", tmp_path / "p.jsonl")
    assert result.exit_code == 0
    assert [line for line in result.stderr.splitlines() if line.startswith("warning:")] == [
        f"warning: the model was trained on detections made with --objects hand and {other} holds ones made with "
        "--objects mobilenet; predictions may be unreliable (extract with --objects hand, or train on a store "
        "extracted with --objects mobilenet)",
        f"warning: the model was trained on detections made with --hands and {other} holds ones made without "
        "--hands; predictions may be unreliable (extract with --hands, or train on a store extracted without "
        "--hands)",
    ]
    same = cli("predict", trained, "--model", tmp_path / "run", "-o", tmp_path / "q.jsonl")
    assert "warning:" not in same.stderr
    said = io.StringIO()
    on = TrainedOn(profile="realtime", setup=load_model(tmp_path / "run")[1].setup)
    # the model's --hands where none is given; the warning where another is
    assert perception_config(PredictConfig(model=tmp_path / "run", extract=ExtractConfig(profile="realtime")), on).hands
    config = PredictConfig(model=tmp_path / "run", extract=ExtractConfig(profile="realtime", hands=False))
    warn_perception(perception_config(config, on), on, Reporter(console=Console(file=said, width=500)))
    assert said.getvalue() == (
        "warning: the model was trained on detections made with --hands and this run extracts without --hands; "
        "predictions may be unreliable (extract with --hands, or train on a store extracted without --hands)\n"
    )


def test_predict_perceives_pixels_with_the_profile_the_model_was_trained_on(cli, monkeypatch, tmp_path):
    import handover_cli.perception.loop as loop

    store = realtime_store(tmp_path / "hand.json", hands=True)
    assert cli("-q", "train", store, "-o", tmp_path / "run", "--method", "logreg").exit_code == 0
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), np.zeros((32, 32, 3), np.uint8))
    seen = []

    def recorded(paths, config, **_):
        seen.append(config)
        return iter(())

    monkeypatch.setattr(loop, "iter_extract", recorded)
    # before, an image without --profile was perceived with accurate's models, whose weights a realtime user lacks
    assert cli("predict", image, "--model", tmp_path / "run").exit_code == 0
    assert cli("predict", image, "--model", tmp_path / "run", "--profile", "fast").exit_code == 0
    assert [(config.profile, config.hands) for config in seen] == [("realtime", True), ("fast", False)]


@needs_mediapipe
def test_the_reach_of_the_real_handover_grows_towards_the_camera_after_the_annotated_start(corsmal_stores):
    """c1 through real BlazePose: its world keypoints give every frame a reach, within its bounds; after the
    annotated start (frame 56) the subject's left wrist comes forward: under 0.1 m in front of its shoulder at
    frames 60-64, over 0.15 m (up to 0.31) at 72-76, as BlazePose estimates depth from one camera (the offering
    right wrist it keeps 0.06-0.13 m in front all along)."""
    records = corsmal_stores["c1"].frames
    matrix, names = feature_matrix(records, "relative+reach")
    column = {name: matrix[:, names.index(name)] for name in REACH_NAMES}
    assert (column["world_present"] == 1).all() and np.isfinite(matrix).all()
    assert (np.abs(column["wrist_forward_ratio_max"]) <= 1).all()
    forward = dict(zip((record.frame for record in records), column["left_wrist_forward"].tolist(), strict=True))
    assert max(forward[60], forward[62], forward[64]) < 0.1
    assert min(forward[72], forward[74], forward[76]) > 0.15
