"""The skeleton renderer, pixel by pixel, and `handover render-skeleton`."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from handover_cli.errors import InputError
from handover_cli.io.store import atomic_write_json
from handover_cli.render.skeleton_image import (
    CENTRE_COLOUR,
    HEAD_COLOUR,
    KEYPOINT_COLOUR,
    LEFT_COLOUR,
    OBJECT_COLOUR,
    RIGHT_COLOUR,
    head_direction,
    render_skeleton,
)
from handover_cli.schemas import (
    FeatureStore,
    FrameRecord,
    HeadPose,
    HeadPoseEstimation,
    KeypointDetection,
    ObjectDetection,
)

BLACK = (0, 0, 0)


def known_record(width=448, height=448, yaw=90.0, pitch=0.0, **fields) -> FrameRecord:
    """Source 448x448 rendered at 224: every coordinate below halves."""
    keypoints = [[400.0, 400.0, 1.0]] * 17
    keypoints[5] = [200.0, 200.0, 1.0]  # left shoulder -> (100, 100)
    keypoints[7] = [200.0, 300.0, 1.0]  # left elbow -> (100, 150)
    keypoints[6] = [300.0, 200.0, 1.0]  # right shoulder -> (150, 100)
    keypoints[8] = [300.0, 300.0, 1.0]  # right elbow -> (150, 150)
    values = dict(
        video_name="v",
        frame=3,
        width=width,
        height=height,
        object_detection=ObjectDetection(
            pred_boxes=[[40.0, 300.0, 120.0, 400.0]], scores=[0.9], labels=["apple"], selected=0
        ),
        keypoint_detection=KeypointDetection(
            pred_boxes=[[150.0, 20.0, 420.0, 420.0]], scores=[0.99], pred_keypoints=[keypoints], selected=0
        ),
        head_pose_estimation=HeadPoseEstimation(
            predictions=[HeadPose(yaw=yaw, pitch=pitch, roll=0.0, box=[200.0, 40.0, 280.0, 120.0], score=0.99)],
            selected=0,
        ),
    )
    values.update(fields)
    return FrameRecord(**values)


def at(image: np.ndarray, x: int, y: int) -> tuple[int, int, int]:
    return tuple(int(v) for v in image[y, x])


def test_known_skeleton_pixel_by_pixel():
    image = render_skeleton(known_record(), size=224)
    assert image.shape == (224, 224, 3) and image.dtype == np.uint8
    assert at(image, 5, 5) == BLACK
    assert at(image, 100, 100) == KEYPOINT_COLOUR  # left shoulder
    assert at(image, 150, 150) == KEYPOINT_COLOUR  # right elbow
    assert at(image, 100, 125) == LEFT_COLOUR  # left upper arm
    assert at(image, 150, 125) == RIGHT_COLOUR  # right upper arm
    assert at(image, 125, 100) == CENTRE_COLOUR  # shoulder to shoulder
    assert at(image, 40, 150) == OBJECT_COLOUR  # top edge of the object box (20, 150)-(60, 200)
    assert at(image, 20, 175) == OBJECT_COLOUR  # its left edge
    assert at(image, 40, 175) == BLACK  # an outline, not filled
    # yaw 90: the face (centre (120, 40)) points to the image's left, arrow 56 px long.
    assert at(image, 90, 40) == HEAD_COLOUR
    assert at(image, 66, 40) == HEAD_COLOUR
    assert at(image, 150, 40) == BLACK
    colours = {tuple(c) for c in image.reshape(-1, 3).tolist()}
    assert colours == {BLACK, KEYPOINT_COLOUR, LEFT_COLOUR, RIGHT_COLOUR, CENTRE_COLOUR, OBJECT_COLOUR, HEAD_COLOUR}


def test_head_arrow_follows_pitch_and_frontal_face_is_a_dot():
    up = render_skeleton(known_record(yaw=0.0, pitch=90.0), size=224)
    assert at(up, 120, 20) == HEAD_COLOUR  # pitch up: the arrow goes up from (120, 40)
    assert at(up, 90, 40) == BLACK
    frontal = render_skeleton(known_record(yaw=0.0, pitch=0.0), size=224)
    assert at(frontal, 120, 40) == HEAD_COLOUR
    assert at(frontal, 120, 30) == BLACK
    assert head_direction(-90.0, 0.0) == pytest.approx((1.0, 0.0))


def test_coordinates_scale_per_axis_with_the_record_size():
    image = render_skeleton(known_record(width=896, height=448), size=224)  # x quarters, y halves
    assert at(image, 50, 100) == KEYPOINT_COLOUR
    assert at(image, 100, 100) == BLACK


def test_missing_parts_are_not_drawn():
    empty = render_skeleton(
        known_record(
            object_detection=ObjectDetection(),
            keypoint_detection=KeypointDetection(),
            head_pose_estimation=HeadPoseEstimation(),
        ),
        size=64,
    )
    assert not empty.any()


def test_legacy_record_needs_a_source_size():
    legacy = known_record(width=None, height=None)
    with pytest.raises(InputError) as err:
        render_skeleton(legacy)
    assert str(err.value) == (
        "frame v/3: the record has no width/height (legacy store); "
        "give the frames' size (render-skeleton --source-size WxH, or extra['source_size'] = [W, H])"
    )
    assert np.array_equal(render_skeleton(legacy, 224, (448, 448)), render_skeleton(known_record(), 224))


def test_render_skeleton_command_writes_pngs_by_key(cli, tmp_path):
    feats = tmp_path / "feats.json"
    records = [known_record(), known_record(frame=7, yaw=0.0)]
    atomic_write_json(feats, FeatureStore(frames=records))
    result = cli("render-skeleton", feats, "-o", tmp_path / "out", "--size", "112")
    assert result.exit_code == 0, result.stderr
    assert result.stdout == ""
    for record in records:
        written = np.asarray(Image.open(tmp_path / "out" / "v" / f"{record.frame}.png"))
        assert np.array_equal(written, render_skeleton(record, 112))


def test_render_skeleton_command_errors(cli, tmp_path):
    feats = tmp_path / "feats.json"
    atomic_write_json(feats, FeatureStore(frames=[known_record(width=None, height=None)]))
    result = cli("render-skeleton", feats, "-o", tmp_path / "out", "--source-size", "640by480")
    assert result.exit_code == 1
    assert result.stderr == "error: --source-size '640by480': expected WIDTHxHEIGHT in pixels, e.g. 640x480\n"
    result = cli("render-skeleton", feats, "-o", tmp_path / "out")
    assert result.exit_code == 1
    assert result.stderr.startswith("error: frame v/3: the record has no width/height (legacy store)")
    assert cli("render-skeleton", feats, "-o", tmp_path / "out", "--source-size", "448x448").exit_code == 0
    atomic_write_json(feats, FeatureStore(frames=[]))
    result = cli("render-skeleton", feats, "-o", tmp_path / "out")
    assert result.stderr == f"error: {feats}: the feature store has no frames; nothing to render\n"
