from __future__ import annotations

import numpy as np
import pytest

from handover_cli.render import drawing
from handover_cli.schemas import FrameRecord

BLACK = (0, 0, 0)


def black(size: int = 500) -> np.ndarray:
    return np.zeros((size, size, 3), dtype=np.uint8)


def colour(image: np.ndarray, x: int, y: int) -> tuple[int, int, int]:
    return tuple(int(c) for c in image[y, x])


def skeleton_keypoints() -> list[list[float]]:
    """Shoulders at (100, 100) and (300, 100); every other joint in the bottom-right corner."""
    keypoints = [[450.0, 450.0, 1.0] for _ in range(17)]
    keypoints[5] = [100.0, 100.0, 1.0]
    keypoints[6] = [300.0, 100.0, 1.0]
    return keypoints


def test_object_box_edges_in_object_colour_and_inside_left_black():
    image = drawing.draw_object(black(), [100, 150, 300, 350], "apple", 0.93)
    assert colour(image, 100, 250) == drawing.OBJECT_COLOUR
    assert colour(image, 300, 250) == drawing.OBJECT_COLOUR
    assert colour(image, 200, 350) == drawing.OBJECT_COLOUR
    assert colour(image, 200, 250) == BLACK
    # the "apple 0.93" strip sits just above the box's top-left corner
    assert colour(image, 101, 145) == drawing.OBJECT_COLOUR


def test_skeleton_limb_and_joint_colours():
    image = drawing.draw_skeleton(black(), skeleton_keypoints())
    assert colour(image, 200, 100) == drawing.LIMB_COLOUR  # middle of the shoulder line
    assert colour(image, 100, 100) == drawing.JOINT_COLOUR
    assert colour(image, 450, 450) == drawing.JOINT_COLOUR
    assert colour(image, 200, 300) == BLACK


def test_face_box():
    image = drawing.draw_face(black(), [200, 50, 260, 120])
    assert colour(image, 200, 80) == drawing.FACE_COLOUR
    assert colour(image, 230, 50) == drawing.FACE_COLOUR
    assert colour(image, 230, 80) == BLACK


def test_head_pose_axes_facing_the_camera():
    """Yaw = pitch = roll = 0: x axis to the right (red), y axis down (green), z axis into the camera (a point)."""
    image = drawing.draw_head_pose(black(), 0.0, 0.0, 0.0, (250, 250), 50)
    red, green, _blue = drawing.AXIS_COLOURS
    assert colour(image, 290, 250) == red
    assert colour(image, 250, 290) == green
    assert colour(image, 210, 250) == BLACK
    assert colour(image, 250, 210) == BLACK


@pytest.mark.parametrize(
    "yaw,pitch,end",
    [(90.0, 0.0, (200.0, 250.0)), (-90.0, 0.0, (300.0, 250.0)), (0.0, 90.0, (250.0, 200.0))],
)
def test_head_pose_z_axis_follows_yaw_and_pitch(yaw, pitch, end):
    _x, _y, z = drawing.head_pose_axes(yaw, pitch, 0.0, (250, 250), 50)
    assert z == pytest.approx(end)
    image = drawing.draw_head_pose(black(), yaw, pitch, 0.0, (250, 250), 50)
    midpoint = (round((250 + end[0]) / 2), round((250 + end[1]) / 2))
    assert colour(image, *midpoint) == drawing.AXIS_COLOURS[2]


def test_head_pose_roll_turns_the_x_axis_down():
    x_axis, _y, _z = drawing.head_pose_axes(0.0, 0.0, 90.0, (250, 250), 50)
    assert x_axis == pytest.approx((250.0, 300.0))


@pytest.mark.parametrize(
    "probability,decision,expected",
    [
        (0.9, 1, drawing.HANDOVER_COLOUR),
        (0.1, 0, drawing.NO_HANDOVER_COLOUR),
        (None, None, drawing.ERROR_COLOUR),
    ],
)
def test_banner_colour_says_the_decision(probability, decision, expected):
    image = drawing.draw_banner(black(), probability, decision, status="error: unreadable")
    assert colour(image, 495, 2) == expected
    assert colour(image, 495, 100) == BLACK


def test_annotate_frame_draws_the_selected_detections_on_a_copy():
    record = FrameRecord(
        video_name="v",
        frame=0,
        object_detection={
            "pred_boxes": [[10, 200, 30, 220], [100, 150, 300, 350]],
            "scores": [0.5, 0.9],
            "labels": ["apple", "apple"],
            "selected": 1,
        },
        keypoint_detection={
            "pred_boxes": [[50, 50, 450, 480]],
            "scores": [0.99],
            "pred_keypoints": [skeleton_keypoints()],
            "selected": 0,
        },
        head_pose_estimation={
            "predictions": [{"yaw": 0.0, "pitch": 0.0, "roll": 0.0, "box": [120, 50, 180, 90]}],
            "selected": 0,
        },
    )
    source = black()
    image = drawing.annotate_frame(source, record, 0.8, 1)
    assert not source.any()
    assert colour(image, 100, 250) == drawing.OBJECT_COLOUR
    assert colour(image, 10, 210) == BLACK  # an unselected object is not drawn
    assert colour(image, 200, 100) == drawing.LIMB_COLOUR
    assert colour(image, 120, 70) == drawing.FACE_COLOUR
    assert colour(image, 165, 70) == drawing.AXIS_COLOURS[0]  # x axis from the face centre (150, 70)
    assert colour(image, 495, 2) == drawing.HANDOVER_COLOUR


def test_annotate_frame_of_an_empty_record_draws_only_the_banner():
    image = drawing.annotate_frame(black(100), FrameRecord(video_name="v", frame=0, status="error: x"), None, None)
    assert colour(image, 95, 2) == drawing.ERROR_COLOUR
    assert not image[60:].any()
