"""Weights: lookup, missing-file lines, the production loading path on stand-ins, checkpoint layouts, `models`."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import socket
from pathlib import Path

import pytest
import torch
from torchvision.models.detection import (
    fasterrcnn_mobilenet_v3_large_fpn,
    fasterrcnn_resnet50_fpn_v2,
    keypointrcnn_resnet50_fpn,
)

from handover_cli.errors import InputError, MissingWeightsError
from handover_cli.perception import HeadPoseEstimator, KeypointDetector, ObjectDetector, build_modules, weights
from handover_cli.perception.headpose import Hopenet, load_hopenet_state
from handover_cli.perception.objects import resolve_classes
from handover_cli.vocab import COCO_CATEGORIES

CPU = torch.device("cpu")
TORCH_DOWNLOAD = torch.hub.download_url_to_file  # the real one, before conftest refuses downloads
FILES = {
    "fasterrcnn_resnet50_fpn_v2": "fasterrcnn_resnet50_fpn_v2_coco-dd69338a.pth",
    "fasterrcnn_mobilenet_v3_large_fpn": "fasterrcnn_mobilenet_v3_large_fpn-fb6a3cc7.pth",
    "keypointrcnn_resnet50_fpn": "keypointrcnn_resnet50_fpn_coco-fc266e95.pth",
    "hopenet": "hopenet_robust_alpha1.pkl",
}
# --profile yolo's, written where the optional ultralytics package is installed
YOLO_FILES = {"yolo11n": "yolo11n.pt", "yolo11n-pose": "yolo11n-pose.pt"}


def missing(name: str, path) -> str:
    return (
        f"{FILES[name]} ({name}) is missing: copy it to {path}, "
        f"or run `handover models fetch {name}` on a machine with network"
    )


def empty_checkpoints():
    return torch.hub.get_dir() + "/checkpoints"


def test_standins_sit_under_the_real_file_names(standin_weights):
    yolo = YOLO_FILES if "yolo11n" in standin_weights.files else {}
    assert {name: path.name for name, path in standin_weights.files.items()} == FILES | yolo
    assert standin_weights.checkpoints == standin_weights.torch_home / "hub" / "checkpoints"
    assert standin_weights.hopenet == standin_weights.checkpoints / "hopenet_robust_alpha1.pkl"
    assert all(path.parent == standin_weights.checkpoints for path in standin_weights.files.values())


def test_lookup_follows_torch_home_and_the_hopenet_variable(standin_torch_home, monkeypatch, tmp_path):
    spec = weights.SPECS["keypointrcnn_resnet50_fpn"]
    assert spec.path() == standin_torch_home.checkpoints / FILES["keypointrcnn_resnet50_fpn"]
    assert weights.HOPENET.path() == standin_torch_home.hopenet
    assert weights.HOPENET.path(tmp_path / "mine.pkl") == tmp_path / "mine.pkl"
    monkeypatch.delenv("HANDOVER_HOPENET_WEIGHTS")
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    assert weights.HOPENET.path() == tmp_path / "hub" / "checkpoints" / "hopenet_robust_alpha1.pkl"


@pytest.mark.parametrize(
    "name,builder",
    [
        ("fasterrcnn_resnet50_fpn_v2", fasterrcnn_resnet50_fpn_v2),
        ("fasterrcnn_mobilenet_v3_large_fpn", fasterrcnn_mobilenet_v3_large_fpn),
        ("keypointrcnn_resnet50_fpn", keypointrcnn_resnet50_fpn),
    ],
)
def test_our_architecture_is_the_one_torchvision_builds_for_its_weights(standin_torch_home, name, builder):
    """torchvision's own builder loads our stand-in strictly, and has the same layers (frozen batch norms, eps)."""
    spec = weights.SPECS[name]
    theirs = builder(weights=spec.weights)  # reads the cached stand-in; the autouse fixture refuses downloads
    ours = spec.build()

    def layers(model):
        return [(key, type(layer).__name__, getattr(layer, "eps", None)) for key, layer in model.named_modules()]

    assert layers(ours) == layers(theirs)
    assert ours.state_dict().keys() == theirs.state_dict().keys()


def test_missing_weights_lines_name_the_file_and_the_exact_place():
    folder = empty_checkpoints()
    modules = build_modules()
    assert modules["object"].missing_weights() == [
        missing("fasterrcnn_resnet50_fpn_v2", f"{folder}/{FILES['fasterrcnn_resnet50_fpn_v2']}")
    ]
    assert ObjectDetector("mobilenet").missing_weights() == [
        missing("fasterrcnn_mobilenet_v3_large_fpn", f"{folder}/{FILES['fasterrcnn_mobilenet_v3_large_fpn']}")
    ]
    assert modules["keypoints"].missing_weights() == [
        missing("keypointrcnn_resnet50_fpn", f"{folder}/{FILES['keypointrcnn_resnet50_fpn']}")
    ]
    assert modules["headpose"].missing_weights() == [missing("hopenet", f"{folder}/hopenet_robust_alpha1.pkl")]


def test_load_without_weights_raises_missing_weights_error(tmp_path):
    for module in (KeypointDetector(), HeadPoseEstimator()):
        with pytest.raises(MissingWeightsError) as err:
            module.load(CPU, "fp32")
        assert err.value.lines == module.missing_weights()
        assert err.value.exit_code == 3
    detector = ObjectDetector(weights_path=tmp_path / "ft.pt")
    with pytest.raises(MissingWeightsError) as err:
        detector.load(CPU, "fp32")
    assert err.value.lines == [
        "ft.pt (fine-tuned fasterrcnn_resnet50_fpn_v2) is missing: check the --detector-weights path"
    ]


def test_missing_weights_reads_no_file(standin_torch_home, monkeypatch):
    monkeypatch.setattr(torch, "load", lambda *a, **k: pytest.fail("missing_weights() must not load"))
    assert all(module.missing_weights() == [] for module in build_modules().values())


def test_models_describe_what_the_store_records(tmp_path):
    modules = build_modules(detector="mobilenet", headpose_weights=tmp_path / "h.pkl")
    assert [info.model_dump() for module in modules.values() for info in module.models()] == [
        {
            "role": "object",
            "name": "fasterrcnn_mobilenet_v3_large_fpn",
            "weights": "COCO_V1",
            "weights_file": FILES["fasterrcnn_mobilenet_v3_large_fpn"],
        },
        {
            "role": "keypoints",
            "name": "keypointrcnn_resnet50_fpn",
            "weights": "COCO_V1",
            "weights_file": FILES["keypointrcnn_resnet50_fpn"],
        },
        {"role": "face", "name": "mtcnn", "weights": "facenet-pytorch", "weights_file": None},
        {"role": "headpose", "name": "hopenet", "weights": "file", "weights_file": str(tmp_path / "h.pkl")},
    ]
    fine_tuned = ObjectDetector(weights_path=tmp_path / "ft.pt").models()[0]
    assert (fine_tuned.weights, fine_tuned.weights_file) == ("file", str(tmp_path / "ft.pt"))


def test_a_corrupt_cached_file_is_one_clear_line(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    spec = weights.SPECS["keypointrcnn_resnet50_fpn"]
    spec.path().parent.mkdir(parents=True)
    spec.path().write_bytes(b"not a checkpoint")
    with pytest.raises(InputError) as err:
        KeypointDetector().load(CPU, "fp32")
    message = str(err.value)
    assert message.startswith(f"{spec.path()}: cannot be read as keypointrcnn_resnet50_fpn weights (")
    assert message.endswith("); delete it and run `handover models fetch keypointrcnn_resnet50_fpn`")
    assert "\n" not in message


# --- Hopenet checkpoint layouts ----------------------------------------------------------------------------


def test_hopenet_loads_the_official_layout_strictly(standin_weights):
    model = Hopenet()
    load_hopenet_state(model, standin_weights.hopenet)
    reference = torch.load(standin_weights.hopenet, weights_only=True)
    assert torch.equal(model.fc_yaw.weight, reference["fc_yaw.weight"])
    assert model.fc_finetune.weight.shape == (3, 2051)
    assert model.fc_yaw.weight.shape == model.fc_pitch.weight.shape == model.fc_roll.weight.shape == (66, 2048)


def test_hopenet_loads_the_old_serialisation_format(standin_weights, tmp_path):
    """The official .pkl files predate the zip format; weights_only=True still reads them."""
    state = torch.load(standin_weights.hopenet, weights_only=True)
    path = tmp_path / "hopenet_alpha1.pkl"
    torch.save(state, path, _use_new_zipfile_serialization=False)
    model = Hopenet()
    load_hopenet_state(model, path)
    assert torch.equal(model.conv1.weight, state["conv1.weight"])


def test_hopenet_loads_the_params_layout_without_fc_finetune(standin_weights, tmp_path):
    state = torch.load(standin_weights.hopenet, weights_only=True)
    del state["fc_finetune.weight"], state["fc_finetune.bias"]
    path = tmp_path / "repackaged.pkl"
    torch.save({"params": state}, path)
    model = Hopenet()
    load_hopenet_state(model, path)
    assert torch.equal(model.fc_roll.bias, state["fc_roll.bias"])


def test_official_layout_without_fc_finetune_is_rejected(standin_weights, tmp_path):
    state = torch.load(standin_weights.hopenet, weights_only=True)
    del state["fc_finetune.weight"], state["fc_finetune.bias"]
    path = tmp_path / "partial.pkl"
    torch.save(state, path)
    with pytest.raises(InputError) as err:
        load_hopenet_state(Hopenet(), path)
    assert str(err.value) == f"{path}: not a Hopenet checkpoint (2 missing keys, e.g. fc_finetune.weight)"


def test_a_detector_checkpoint_given_as_hopenet_is_a_clear_error(standin_weights, tmp_path):
    path = standin_weights.files["fasterrcnn_mobilenet_v3_large_fpn"]
    with pytest.raises(InputError) as err:
        load_hopenet_state(Hopenet(), path)
    assert str(err.value).startswith(f"{path}: not a Hopenet checkpoint (")
    assert "missing keys, e.g. conv1.weight; " in str(err.value)
    assert "unexpected keys, e.g. backbone." in str(err.value)


def test_a_wrongly_shaped_hopenet_is_a_clear_error(standin_weights, tmp_path):
    state = torch.load(standin_weights.hopenet, weights_only=True)
    state["fc_yaw.weight"] = torch.zeros(62, 2048)
    path = tmp_path / "bins62.pkl"
    torch.save(state, path)
    with pytest.raises(InputError) as err:
        load_hopenet_state(Hopenet(), path)
    assert str(err.value) == (
        f"{path}: not a Hopenet checkpoint (size mismatch for fc_yaw.weight: copying a param with shape "
        "torch.Size([62, 2048]) from checkpoint, the shape in current model is torch.Size([66, 2048]).)"
    )


def test_a_pickled_object_is_refused(tmp_path):
    """weights_only=True: a checkpoint that would run code is not loaded."""
    path = tmp_path / "evil.pkl"
    torch.save({"params": shutil.rmtree}, path)
    with pytest.raises(InputError) as err:
        load_hopenet_state(Hopenet(), path)
    assert str(err.value).startswith(f"{path}: cannot be read as a Hopenet checkpoint (Weights only load failed")


def test_headpose_load_uses_the_explicit_path_first(standin_weights, tmp_path):
    state = torch.load(standin_weights.hopenet, weights_only=True)
    state["fc_yaw.bias"] = torch.full((66,), 7.0)
    path = tmp_path / "explicit.pkl"
    torch.save(state, path)
    estimator = HeadPoseEstimator(weights_path=path)
    estimator.load(CPU, "fp32")
    assert torch.equal(estimator.model.fc_yaw.bias, state["fc_yaw.bias"])


# --- object classes and fine-tuned detector checkpoints ----------------------------------------------------


def test_object_classes_by_coco_name():
    assert resolve_classes(["cup", "apple", "cup"], COCO_CATEGORIES) == ["cup", "apple"]
    everything = resolve_classes(["any"], COCO_CATEGORIES)
    assert len(everything) == 79 and "person" not in everything and "N/A" not in everything
    assert "__background__" not in everything and "apple" in everything


def test_unknown_object_class_lists_close_matches():
    with pytest.raises(InputError) as err:
        ObjectDetector(classes=("appel",))
    assert str(err.value) == "unknown object class 'appel' (close matches: apple; or `any` for every class but person)"
    with pytest.raises(InputError) as err:
        ObjectDetector(classes=("N/A",))
    assert str(err.value).startswith("unknown object class 'N/A' (")


def test_unknown_detector_arch():
    with pytest.raises(InputError) as err:
        ObjectDetector("yolo")
    assert str(err.value) == "unknown detector 'yolo'; use one of resnet50, mobilenet"


def fine_tuned_checkpoint(path, categories, arch="mobilenet", key="state_dict"):
    model = weights.SPECS["fasterrcnn_mobilenet_v3_large_fpn"].builder(len(categories))
    torch.save({key: model.state_dict(), "categories": categories, "arch": arch}, path)
    return model


def test_fine_tuned_checkpoint_with_fewer_classes(tmp_path):
    path = tmp_path / "ft.pt"
    saved = fine_tuned_checkpoint(path, ["__background__", "apple", "mug"])
    detector = ObjectDetector("mobilenet", weights_path=path, classes=("mug",), min_size=160)
    detector.load(CPU, "fp32")
    assert detector.categories == ["__background__", "apple", "mug"]
    assert detector.classes == ["mug"]
    assert detector.model.roi_heads.box_predictor.cls_score.out_features == 3
    assert torch.equal(
        detector.model.roi_heads.box_predictor.cls_score.weight, saved.roi_heads.box_predictor.cls_score.weight
    )
    any_class = ObjectDetector("mobilenet", weights_path=path, classes=("any",), min_size=160)
    any_class.load(CPU, "fp32")
    assert any_class.classes == ["apple", "mug"]


def test_fine_tuned_checkpoint_is_checked_against_its_own_categories(tmp_path):
    path = tmp_path / "ft.pt"
    fine_tuned_checkpoint(path, ["__background__", "apple", "mug"])
    with pytest.raises(InputError) as err:
        ObjectDetector("mobilenet", weights_path=path, classes=("banana",)).load(CPU, "fp32")
    assert str(err.value) == "unknown object class 'banana' (e.g. apple, mug; or `any` for every class but person)"


def test_fine_tuned_checkpoint_for_another_arch(tmp_path):
    path = tmp_path / "ft.pt"
    fine_tuned_checkpoint(path, ["__background__", "apple"], arch="mobilenet")
    with pytest.raises(InputError) as err:
        ObjectDetector("resnet50", weights_path=path).load(CPU, "fp32")
    assert str(err.value) == f"{path}: checkpoint is for --detector mobilenet, not resnet50; pass --detector mobilenet"


def test_plain_state_dict_checkpoint_is_coco(standin_weights, tmp_path):
    path = tmp_path / "plain.pt"
    shutil.copy(standin_weights.files["fasterrcnn_mobilenet_v3_large_fpn"], path)
    detector = ObjectDetector("mobilenet", weights_path=path, min_size=160)
    detector.load(CPU, "fp32")
    assert detector.categories == list(COCO_CATEGORIES)


# --- `handover models list` / `fetch` ----------------------------------------------------------------------


def test_models_list_tsv_when_everything_is_missing(cli, monkeypatch):
    from handover_cli.perception import mediapipe_body

    monkeypatch.setattr(mediapipe_body.importlib.util, "find_spec", lambda name: None)  # mediapipe not installed
    result = cli("models", "list")
    assert result.exit_code == 0
    folder = empty_checkpoints()
    assert result.stdout.splitlines() == [
        "name\trole\tfile\tsize_mib\tstatus\tpath",
        f"fasterrcnn_resnet50_fpn_v2\tobject\t{FILES['fasterrcnn_resnet50_fpn_v2']}\t167.104\tmissing\t"
        f"{folder}/{FILES['fasterrcnn_resnet50_fpn_v2']}",
        f"fasterrcnn_mobilenet_v3_large_fpn\tobject\t{FILES['fasterrcnn_mobilenet_v3_large_fpn']}\t74.239\tmissing\t"
        f"{folder}/{FILES['fasterrcnn_mobilenet_v3_large_fpn']}",
        f"keypointrcnn_resnet50_fpn\tkeypoints\t{FILES['keypointrcnn_resnet50_fpn']}\t226.054\tmissing\t"
        f"{folder}/{FILES['keypointrcnn_resnet50_fpn']}",
        f"hopenet\theadpose\thopenet_robust_alpha1.pkl\t\tmissing\t{folder}/hopenet_robust_alpha1.pkl",
        f"yolo11n\tobject\tyolo11n.pt\t\tmissing\t{folder}/yolo11n.pt",
        f"yolo11n-pose\tkeypoints\tyolo11n-pose.pt\t\tmissing\t{folder}/yolo11n-pose.pt",
        f"alexnet\tbaseline\talexnet-owt-7be5be79.pth\t233.087\tmissing\t{folder}/alexnet-owt-7be5be79.pth",
        f"resnet50\tbaseline\tresnet50-0676ba61.pth\t97.781\tmissing\t{folder}/resnet50-0676ba61.pth",
        "blazepose-full\tkeypoints\tpose_landmark_full.tflite\t\tmissing\tpip install --no-deps mediapipe==0.10.21 "
        "'handover-cli[mediapipe]'",
    ]
    assert "missing" in result.stderr  # the table for humans


@pytest.mark.skipif(importlib.util.find_spec("mediapipe") is None, reason="mediapipe is not installed")
def test_models_list_shows_blazepose_inside_the_mediapipe_wheel(cli):
    rows = json.loads(cli("-q", "models", "list", "--json").stdout)
    (row,) = [row for row in rows if row["name"] == "blazepose-full"]
    wheel = Path(importlib.util.find_spec("mediapipe").submodule_search_locations[0])
    path = wheel / "modules" / "pose_landmark" / "pose_landmark_full.tflite"
    assert (row["present"], row["path"]) == (True, str(path))
    assert row["size_mib"] == pytest.approx(6.142, abs=0.001)  # 6440512 bytes in mediapipe 0.10.21


def test_models_list_json_with_standins_present(cli, standin_torch_home):
    result = cli("-q", "models", "list", "--json")
    assert result.exit_code == 0 and result.stderr == ""
    rows = json.loads(result.stdout)[:-1]  # the last, BlazePose, is inside the mediapipe wheel (the test above)
    assert [(row["name"], row["present"], row["path"]) for row in rows] == [
        *[(name, True, str(standin_torch_home.files[name])) for name in FILES],
        *[
            (name, name in standin_torch_home.files, str(standin_torch_home.checkpoints / file))
            for name, file in YOLO_FILES.items()
        ],
        ("alexnet", False, str(standin_torch_home.checkpoints / "alexnet-owt-7be5be79.pth")),
        ("resnet50", False, str(standin_torch_home.checkpoints / "resnet50-0676ba61.pth")),
    ]
    hopenet = rows[3]
    assert hopenet["size_mib"] == round(os.path.getsize(standin_torch_home.hopenet) / 2**20, 3)


def test_models_fetch_without_network_is_one_line(cli):
    result = cli("models", "fetch", "keypointrcnn_resnet50_fpn")
    assert result.exit_code == 1
    url = "https://download.pytorch.org/models/keypointrcnn_resnet50_fpn_coco-fc266e95.pth"
    path = f"{empty_checkpoints()}/{FILES['keypointrcnn_resnet50_fpn']}"
    assert [line for line in result.stderr.splitlines() if line.startswith("error:")] == [
        f"error: cannot download keypointrcnn_resnet50_fpn from {url} (a test tried to download {url}); "
        f"check the network, or copy {FILES['keypointrcnn_resnet50_fpn']} to {path} by hand"
    ]
    assert result.stdout == ""


def test_models_fetch_unknown_name(cli):
    result = cli("models", "fetch", "yolo")
    assert result.exit_code == 1
    assert result.stderr == (
        "error: unknown model 'yolo'; known models: fasterrcnn_resnet50_fpn_v2, fasterrcnn_mobilenet_v3_large_fpn, "
        "keypointrcnn_resnet50_fpn, hopenet, yolo11n, yolo11n-pose, alexnet, resnet50\n"
    )


def test_models_fetch_hopenet_from_a_url(cli, standin_weights, monkeypatch, tmp_path):
    def fake_download(url, dst, *args, **kwargs):
        assert url == "https://example.org/hopenet.pkl"
        shutil.copy(standin_weights.hopenet, dst)

    monkeypatch.setattr(torch.hub, "download_url_to_file", fake_download)
    target = tmp_path / "h.pkl"
    result = cli(
        "-q", "models", "fetch", "hopenet", "--url", "https://example.org/hopenet.pkl", "--headpose-weights", target
    )
    assert result.exit_code == 0, result.stderr
    assert result.stdout == f"{target}\n"
    assert target.read_bytes() == standin_weights.hopenet.read_bytes()


def test_models_fetch_hopenet_that_is_no_checkpoint_is_removed(cli, monkeypatch, tmp_path):
    monkeypatch.setattr(torch.hub, "download_url_to_file", lambda url, dst, *a, **k: open(dst, "w").write("<html>"))
    target = tmp_path / "h.pkl"
    result = cli("models", "fetch", "hopenet", "--headpose-weights", target)
    assert result.exit_code == 1
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1
    assert errors[0].startswith(f"error: {target}: cannot be read as a Hopenet checkpoint (")
    assert errors[0].endswith("); the download was removed: fetch it by hand and pass --url or copy it")
    assert not target.exists()


def test_a_bad_hopenet_download_leaves_the_file_there_as_it_was(cli, monkeypatch, tmp_path):
    monkeypatch.setattr(torch.hub, "download_url_to_file", lambda url, dst, *a, **k: open(dst, "w").write("<html>"))
    target = tmp_path / "h.pkl"
    target.write_bytes(b"the Hopenet file already there")
    result = cli("models", "fetch", "hopenet", "--headpose-weights", target)
    assert result.exit_code == 1
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert errors[0].startswith(f"error: {target}: cannot be read as a Hopenet checkpoint (")
    assert errors[0].endswith(
        "); the download was removed and the file there left as it was: fetch it by hand and pass --url or copy it"
    )
    assert target.read_bytes() == b"the Hopenet file already there"
    assert [path.name for path in tmp_path.iterdir()] == ["h.pkl"]  # no temp file left


def test_a_failed_hopenet_download_leaves_no_partial_file_under_its_name(cli, monkeypatch, tmp_path):
    def cut_off(url, dst, *args, **kwargs):
        open(dst, "wb").write(b"half a checkpoint")
        raise ConnectionResetError("Connection reset by peer")

    monkeypatch.setattr(torch.hub, "download_url_to_file", cut_off)
    target = tmp_path / "h.pkl"
    result = cli("models", "fetch", "hopenet", "--url", "https://example.org/h.pkl", "--headpose-weights", target)
    assert (result.exit_code, result.stderr) == (
        1,
        "hopenet: downloading to " + str(target) + "\n"
        "error: cannot download hopenet from https://example.org/h.pkl (Connection reset by peer); check the network, "
        f"or copy h.pkl to {target} by hand\n",
    )
    assert list(tmp_path.iterdir()) == []


def test_quiet_fetch_shows_no_download_progress(cli, monkeypatch, standin_weights, tmp_path):
    shown = []

    def fake_download(url, dst, hash_prefix=None, progress=True):
        shown.append(progress)
        shutil.copy(standin_weights.hopenet, dst)

    monkeypatch.setattr(torch.hub, "download_url_to_file", fake_download)
    assert cli("-q", "models", "fetch", "hopenet", "--headpose-weights", tmp_path / "h.pkl").exit_code == 0
    assert cli("models", "fetch", "hopenet", "--headpose-weights", tmp_path / "h.pkl").exit_code == 0
    assert shown == [False, True]


def test_a_hopenet_path_under_a_file_names_the_file_before_downloading(cli, tmp_path):
    (tmp_path / "weights").write_text("")
    result = cli("models", "fetch", "hopenet", "--headpose-weights", tmp_path / "weights" / "h.pkl")
    assert (result.exit_code, result.stderr.splitlines()[-1]) == (
        1,
        f"error: {tmp_path / 'weights'}: exists and is a file, not a folder; choose another output path",
    )


@pytest.mark.parametrize("names", [["alexnet"], ["--profile", "yolo"]])
def test_url_without_hopenet_among_the_models_is_refused(cli, names):
    result = cli("models", "fetch", *names, "--url", "https://example.org/h.pkl")
    assert (result.exit_code, result.stdout, result.stderr) == (
        1,
        "",
        "error: --url is for hopenet only, which is not among the models to fetch; name hopenet or leave --url out\n",
    )


def test_a_model_named_twice_is_fetched_once(cli, monkeypatch, standin_weights, tmp_path):
    downloads = []

    def fake_download(url, dst, *args, **kwargs):
        downloads.append(url)
        shutil.copy(standin_weights.hopenet, dst)

    monkeypatch.setattr(torch.hub, "download_url_to_file", fake_download)
    target = tmp_path / "h.pkl"
    result = cli("-q", "models", "fetch", "hopenet", "hopenet", "--headpose-weights", target)
    assert (result.exit_code, result.stdout, len(downloads)) == (0, f"{target}\n", 1)


def test_a_server_that_never_answers_is_given_up_on(cli, monkeypatch, tmp_path):
    monkeypatch.setattr(torch.hub, "download_url_to_file", TORCH_DOWNLOAD)
    monkeypatch.setattr(weights, "DOWNLOAD_WAIT_S", 0.2)
    for name in ("http_proxy", "HTTP_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(name, raising=False)
    target = tmp_path / "h.pkl"
    with socket.socket() as silent:  # accepts connections (the backlog) and never answers
        silent.bind(("127.0.0.1", 0))
        silent.listen(1)
        url = f"http://127.0.0.1:{silent.getsockname()[1]}/h.pkl"
        result = cli("-q", "models", "fetch", "hopenet", "--url", url, "--headpose-weights", target)
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: cannot download hopenet from {url} (timed out); check the network, "
        f"or copy h.pkl to {target} by hand\n",
    )
    assert list(tmp_path.iterdir()) == []
    assert socket.getdefaulttimeout() is None


def test_plain_fetch_leaves_the_baselines_backbones_alone(cli, standin_torch_home):
    result = cli("models", "fetch")
    assert result.exit_code == 0 and result.stdout == ""
    assert [line.split(":")[0] for line in result.stderr.splitlines()] == list(FILES)
