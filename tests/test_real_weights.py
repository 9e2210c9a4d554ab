"""With the real pretrained weights in the user's torch cache (`make test-slow`): the whole extraction on a
real photo gives plausible detections. Skipped, naming the missing files, where the weights are absent."""

from __future__ import annotations

import shutil

import pytest
from conftest import USER_HOPENET, USER_TORCH_HOME

from handover_cli.perception import build_modules
from handover_cli.schemas import load_feature_store
from handover_cli.stages.extract import ExtractConfig, extract

pytestmark = pytest.mark.slow


@pytest.fixture
def real_weights(monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(USER_TORCH_HOME))
    if USER_HOPENET:
        monkeypatch.setenv("HANDOVER_HOPENET_WEIGHTS", USER_HOPENET)
    missing = [line for module in build_modules().values() for line in module.missing_weights()]
    if missing:
        pytest.skip("real weights absent: " + "; ".join(missing))


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_astronaut_gives_one_person_whose_face_is_found_and_frontal(real_weights, astronaut_path, tmp_path, precision):
    frames = tmp_path / "frames" / "astronaut"
    frames.mkdir(parents=True)
    shutil.copy(astronaut_path, frames / "astronaut_000000.png")
    config = ExtractConfig(device="cpu", precision=precision, object_classes=["any"])
    summary = extract([tmp_path / "frames"], tmp_path / "feats.json", config)
    assert (summary.ok, summary.no_person, summary.no_face) == (1, 0, 0)
    record = load_feature_store(tmp_path / "feats.json").frames[0]
    people = record.keypoint_detection
    face = record.head_pose_estimation.predictions[record.head_pose_estimation.selected]
    nose_x, nose_y, _ = people.pred_keypoints[people.selected][0]
    x1, y1, x2, y2 = face.box
    # The fixture's known face box is about [181, 62, 268, 172]; the nose must fall inside it.
    assert x1 <= nose_x <= x2 and y1 <= nose_y <= y2
    assert abs(face.yaw) < 45 and abs(face.pitch) < 45 and abs(face.roll) < 45
