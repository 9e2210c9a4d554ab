from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import ANGLES, BOX, KEYPOINTS, frame

from handover_cli.errors import InputError
from handover_cli.learning.detections import has_object
from handover_cli.learning.features import (
    REPRESENTATIONS,
    apply_no_object_rule,
    feature_matrix,
    training_labels,
)
from handover_cli.learning.mlp import Standardiser
from handover_cli.schemas import FrameRecord


def row(record: FrameRecord, representation: str) -> np.ndarray:
    matrix, names = feature_matrix([record], representation)
    assert matrix.dtype == np.float32 and matrix.shape == (1, len(names))
    return matrix[0]


def upper_body(dx: float = 0.0, dy: float = 0.0) -> list[float]:
    return [value for i in range(11) for value in (10.0 + i - dx, 20.0 + 2 * i - dy)]


def exactly(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float32)


def test_sizes_match_the_paper():
    assert len(REPRESENTATIONS["relative"].names) == 26
    assert len(REPRESENTATIONS["absolute"].names) == 29
    assert len(REPRESENTATIONS["relative-kwan2020"].names) == 26
    assert len(REPRESENTATIONS["absolute-kwan2020"].names) == 29
    assert REPRESENTATIONS["relative"].names[:3] == ["object_present", "nose_dx", "nose_dy"]
    assert REPRESENTATIONS["absolute"].names[:5] == ["object_cx", "object_cy", "object_w", "object_h", "nose_x"]


def test_relative_is_keypoints_minus_the_object_centre():
    np.testing.assert_array_equal(row(frame(), "relative"), exactly([1.0, *upper_body(120, 230), *ANGLES]))


def test_absolute_is_centre_size_and_pixels():
    np.testing.assert_array_equal(row(frame(), "absolute"), exactly([120, 230, 40, 60, *upper_body(), *ANGLES]))


def test_kwan2020_variants_use_the_top_left_corner_and_corners():
    np.testing.assert_array_equal(row(frame(), "relative-kwan2020"), exactly([1.0, *upper_body(100, 200), *ANGLES]))
    np.testing.assert_array_equal(row(frame(), "absolute-kwan2020"), exactly([*BOX, *upper_body(), *ANGLES]))


@pytest.mark.parametrize("name,n_object", [("relative", 1), ("absolute", 4), ("relative-kwan2020", 1)])
def test_no_object_zeroes_everything_and_angles_are_the_sentinel(name, n_object):
    values = row(frame(objects=()), name)
    np.testing.assert_array_equal(values, exactly([0.0] * (n_object + 22) + [-999.0] * 3))


def test_no_face_gives_sentinel_angles_only():
    np.testing.assert_array_equal(
        row(frame(faces=()), "relative"), exactly([1.0, *upper_body(120, 230), -999, -999, -999])
    )


def test_no_person_gives_zero_keypoints():
    np.testing.assert_array_equal(row(frame(people=()), "absolute"), exactly([120, 230, 40, 60, *[0.0] * 22, *ANGLES]))


def test_the_selected_detections_are_used_not_the_first():
    other_person = [[0.0, 0.0, 1.0]] * 17
    record = frame(
        objects=([0, 0, 10, 10], BOX), people=(other_person, KEYPOINTS), object_selected=1, person_selected=1
    )
    np.testing.assert_array_equal(row(record, "relative"), row(frame(), "relative"))


def test_has_object_follows_the_selection():
    assert has_object(frame())
    assert not has_object(frame(objects=()))


# A person with shoulders 40 px apart, a straight left arm reaching the object and a bent right arm.
POSE = [[0.0, 0.0, 4.0]] * 17
POSE = [list(point) for point in POSE]
for index, (x, y) in {
    5: (140, 100),
    6: (100, 100),
    7: (180, 100),
    8: (100, 140),
    9: (220, 100),
    10: (130, 140),
}.items():
    POSE[index] = [float(x), float(y), 4.0]
OBJECT_AT_LEFT_WRIST = [210.0, 90.0, 230.0, 110.0]


def normalised(record: FrameRecord) -> dict[str, float]:
    matrix, names = feature_matrix([record], "normalised")
    return dict(zip(names, matrix[0].tolist(), strict=True))


def test_normalised_measures_in_shoulder_widths():
    values = normalised(frame(objects=(OBJECT_AT_LEFT_WRIST,), people=(POSE,), faces=([45.0, -9.0, 0.0],)))
    expected = {
        "object_present": 1.0,
        "person_present": 1.0,
        "face_present": 1.0,
        "object_w_scaled": 0.5,
        "object_h_scaled": 0.5,
        "left_wrist_dx_scaled": 0.0,
        "right_wrist_dx_scaled": (130 - 220) / 40,
        "right_wrist_dy_scaled": (140 - 100) / 40,
        "left_wrist_object_distance": 0.0,
        "right_wrist_object_distance": math.sqrt(90**2 + 40**2) / 40,
        "nearest_wrist_object_distance": 0.0,
        "left_elbow_cosine": -1.0,
        "right_elbow_cosine": 0.0,
        "left_arm_extension": 2.0,
        "right_arm_extension": 1.25,
        "nose_confidence": 1 / (1 + math.exp(-1.0)),
        "yaw_scaled": 0.5,
        "pitch_scaled": -0.1,
        "roll_scaled": 0.0,
    }
    for name, value in expected.items():
        assert values[name] == pytest.approx(value, abs=1e-6), name


def test_normalised_uses_flags_not_sentinels():
    no_object = normalised(frame(objects=(), people=(POSE,), faces=()))
    assert no_object["object_present"] == 0.0 and no_object["face_present"] == 0.0
    assert no_object["left_wrist_dx_scaled"] == 0.0 and no_object["nearest_wrist_object_distance"] == 0.0
    assert no_object["left_arm_extension"] == 2.0
    assert no_object["yaw_scaled"] == 0.0
    no_person = normalised(frame(objects=(OBJECT_AT_LEFT_WRIST,), people=()))
    assert no_person["person_present"] == 0.0 and no_person["object_present"] == 1.0
    assert no_person["left_arm_extension"] == 0.0 and no_person["nose_confidence"] == 0.0
    assert no_person["object_w_scaled"] == 0.0
    matrix, _ = feature_matrix([frame(objects=(), people=(), faces=())], "normalised")
    assert not (matrix == -999).any()


def test_empty_records_give_an_empty_matrix_of_the_right_width():
    matrix, names = feature_matrix([], "absolute")
    assert matrix.shape == (0, 29) and matrix.dtype == np.float32 and len(names) == 29


def test_unknown_representation_is_one_clear_line():
    with pytest.raises(InputError) as err:
        feature_matrix([frame()], "pixels")
    assert str(err.value) == (
        "unknown representation 'pixels'; choose from geometry, invariant, relative, absolute, relative-kwan2020, "
        "absolute-kwan2020, normalised, all"
    )


def test_no_object_rule_in_labels_and_probabilities():
    records = [frame(label=1), frame(objects=(), label=1), frame(label=0)]
    np.testing.assert_array_equal(training_labels(records, True), [1, 0, 0])
    np.testing.assert_array_equal(training_labels(records, False), [1, 1, 0])
    probabilities = np.asarray([0.9, 0.8, 0.1], dtype=np.float32)
    np.testing.assert_array_equal(apply_no_object_rule(probabilities, records, True), exactly([0.9, 0.0, 0.1]))
    np.testing.assert_array_equal(apply_no_object_rule(probabilities, records, False), probabilities)


def test_standardiser_turns_sentinels_into_a_flag_and_a_neutral_value():
    train = np.asarray([[1.0, -999.0], [3.0, 10.0], [5.0, 30.0]], dtype=np.float32)
    standardiser = Standardiser.fit(train)
    assert standardiser.flagged == [1]
    np.testing.assert_allclose(standardiser.mean, [3.0, 20.0])
    out = standardiser.transform(np.asarray([[3.0, -999.0], [5.0, 30.0], [-999.0, 20.0]], dtype=np.float32))
    # column 0 was never missing in training: no flag, but a sentinel still becomes the neutral 0
    np.testing.assert_allclose(out, [[0.0, 0.0, 1.0], [2 / math.sqrt(8 / 3), 1.0, 0.0], [0.0, 0.0, 0.0]], rtol=1e-6)
