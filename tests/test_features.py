from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from helpers import ANGLES, BOX, KEYPOINTS, frame
from hypothesis import given, settings
from hypothesis import strategies as st

from handover_cli.dev.synthetic import synthetic_store
from handover_cli.errors import InputError
from handover_cli.learning.detections import has_object
from handover_cli.learning.extra_features import HANDS_NAMES, REACH_NAMES
from handover_cli.learning.features import (
    REPRESENTATIONS,
    apply_no_object_rule,
    check_fields,
    feature_matrix,
    feature_module,
    get_representation,
    training_labels,
)
from handover_cli.learning.inputs import mirror_record
from handover_cli.learning.mlp import Standardiser
from handover_cli.schemas import FrameRecord, Hand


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


# --- the extras of --profile realtime stores: +reach, +hands ----------------------------------------------


def test_todays_representations_of_an_old_store_are_byte_for_byte_those_before_the_extras():
    """sha256 of every registered representation's matrix and names on a synthetic store (no MediaPipe field), as
    the base commit (2fcefdb) computed it."""
    digest = hashlib.sha256()
    records = synthetic_store(2, 10, seed=3).frames
    for name in REPRESENTATIONS:
        matrix, names = feature_matrix(records, name)
        digest.update(matrix.tobytes())
        digest.update(",".join(names).encode())
    assert digest.hexdigest() == "ed02846e04216ed0fc8e56326fe2bb74a5eef34a33b716cbd1fc73dcd22d5b71"


# World keypoints (metres): the left arm straight out towards the camera (-z), the right one hanging, a little back.
WORLD = [[0.0, 0.0, 0.0] for _ in range(17)]
WORLD[5], WORLD[7], WORLD[9] = [0.2, -0.5, 0.0], [0.2, -0.5, -0.3], [0.2, -0.5, -0.55]
WORLD[6], WORLD[8], WORLD[10] = [-0.2, -0.5, 0.0], [-0.2, -0.2, 0.0], [-0.2, 0.05, 0.05]
# BlazePose's hand points, left hand then right: wrist, pinky, index, thumb (pixels); the elbows and wrists of
# `PIXELS`: forearms 20 px long.
PIXELS = [[10.0 + i, 20.0, 4.0] for i in range(17)]
PIXELS[7], PIXELS[9], PIXELS[8], PIXELS[10] = (
    [100.0, 80.0, 4.0],
    [100.0, 100.0, 4.0],
    [50.0, 80.0, 4.0],
    [50.0, 100.0, 4.0],
)
HAND_POINTS = [[100.0, 100.0, 4.0], [100.0, 110.0, 4.0], [110.0, 100.0, 4.0], [100.0, 90.0, 4.0]] + [
    [50.0, 100.0, 4.0], [50.0, 100.0, 4.0], [50.0, 100.0, 4.0], [50.0, 100.0, 4.0]
]  # fmt: skip


def landmarks(tip: float) -> list[list[float]]:
    """21 hand landmarks: the wrist at the origin, the middle knuckle 10 px up, the five fingertips `tip` px away."""
    points = [[0.0, -5.0, 0.0] for _ in range(21)]
    points[0], points[9] = [0.0, 0.0, 0.0], [0.0, -10.0, 0.0]
    for index in (4, 8, 12, 16, 20):
        points[index] = [0.0, -tip, 0.0]
    return points


def realtime_frame(hands=(("right", 0.9, 20.0), ("right", 0.5, 5.0), ("left", 0.8, 8.0))) -> FrameRecord:
    record = frame(people=(PIXELS,))
    people = record.keypoint_detection.model_copy(
        update={
            "world_keypoints": [WORLD],
            "hand_points": [HAND_POINTS],
            "hands": [Hand(side=side, score=score, landmarks=landmarks(tip)) for side, score, tip in hands],
        }
    )
    return record.model_copy(update={"keypoint_detection": people})


def extra_columns(record: FrameRecord, representation: str) -> dict[str, float]:
    matrix, names = feature_matrix([record], representation)
    base = len(REPRESENTATIONS[representation.split("+")[0]].names)
    return dict(zip(names[base:], matrix[0, base:].tolist(), strict=True))


def test_reach_is_each_wrists_depth_in_front_of_its_shoulder():
    right_arm = 0.3 + math.hypot(0.25, 0.05)
    expected = [1.0, 0.55, -0.05, 1.0, -0.05 / right_arm, 1.0]
    assert extra_columns(realtime_frame(), "relative+reach") == dict(
        zip(REACH_NAMES, exactly(expected).tolist(), strict=True)
    )


def test_hands_are_the_openness_of_each_sides_best_hand_and_blazeposes_spread():
    # left: the 8 px fingertips over a 10 px palm; right: the more confident of two (20 px, not 5 px); BlazePose's
    # left hand points 10 px from the wrist over a 20 px forearm, the right ones all on the wrist
    expected = [1.0, 0.5, 0.0, 1.0, 1.0, 0.8, 2.0]
    assert extra_columns(realtime_frame(), "relative+hands") == dict(
        zip(HANDS_NAMES, exactly(expected).tolist(), strict=True)
    )
    none = extra_columns(realtime_frame(hands=()), "relative+hands")
    assert none == dict(zip(HANDS_NAMES, [1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0], strict=True))


def test_extras_are_zero_with_their_flags_off_where_the_record_has_no_field():
    old = frame()
    assert set(extra_columns(old, "geometry+reach+hands").values()) == {0.0}
    assert set(extra_columns(frame(people=()), "relative+reach").values()) == {0.0}


def test_only_a_store_whose_people_lack_an_extras_field_is_refused():
    check_fields("relative+reach+hands", [realtime_frame(), frame()], "rt.json")
    check_fields("relative+reach", [frame(people=())], "nobody.json")  # nobody found: the flags say so
    check_fields("relative", [frame()], "old.json")
    with pytest.raises(InputError) as err:
        check_fields("geometry+hands", [frame(), frame(people=())], "old.json")
    assert str(err.value) == (
        "old.json: representation geometry+hands reads keypoint_detection.hand_points, which none of its frames "
        "holds; re-extract it with `handover extract --profile realtime`, or leave out +hands"
    )


def test_extras_follow_the_base_in_the_catalogs_order_whatever_order_they_are_named_in():
    rep = get_representation("relative+hands+reach")
    assert rep.name == "relative+reach+hands" and get_representation(rep.name) is rep
    assert rep.names == REPRESENTATIONS["relative"].names + list(REACH_NAMES) + list(HANDS_NAMES)
    assert rep.fields == ("world_keypoints", "hand_points")
    assert {feature_module(name) for name in REACH_NAMES + HANDS_NAMES} == {"keypoints"}
    assert get_representation("relative") is REPRESENTATIONS["relative"]


@pytest.mark.parametrize(
    "name,line",
    [
        ("relative+depth", "representation 'relative+depth': unknown extra 'depth'; add extras to a representation "
         "as NAME+reach+hands"),
        ("relative+reach+reach", "representation 'relative+reach+reach': an extra named twice; add extras to a "
         "representation as NAME+reach+hands"),
        ("pixels+reach", "unknown representation 'pixels+reach'; choose from geometry, invariant, relative, "
         "absolute, relative-kwan2020, absolute-kwan2020, normalised, all"),
    ],
)  # fmt: skip
def test_a_wrong_extra_is_one_clear_line(name, line):
    with pytest.raises(InputError) as err:
        get_representation(name)
    assert str(err.value) == line


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
point3 = st.lists(finite, min_size=3, max_size=3)


@settings(max_examples=60, deadline=None)
@given(
    world=st.lists(point3, min_size=17, max_size=17),
    hand=st.lists(point3, min_size=21, max_size=21),
    points=st.lists(point3, min_size=8, max_size=8),
)
def test_extras_are_finite_and_within_their_bounds_for_any_finite_detections(world, hand, points):
    record = realtime_frame(hands=())
    people = record.keypoint_detection.model_copy(
        update={
            "world_keypoints": [world],
            "hand_points": [points],
            "hands": [Hand(side="left", score=1.0, landmarks=hand)],
        }
    )
    values = extra_columns(record.model_copy(update={"keypoint_detection": people}), "relative+reach+hands")
    assert all(math.isfinite(value) for value in values.values())
    bounds = {"forward": 1.5, "ratio": 1.0, "spread": 2.0, "openness": 4.0}
    for name, value in values.items():
        limit = next((bound for part, bound in bounds.items() if part in name), 1.0)
        assert -limit <= value <= limit and (value >= 0 or "forward" in name), (name, value)


def test_a_mirrored_realtime_record_swaps_the_extras_sides():
    record = realtime_frame()
    mirrored, original = (extra_columns(r, "relative+reach+hands") for r in (mirror_record(record), record))
    for name, value in original.items():
        other = name.replace("left", "@").replace("right", "left").replace("@", "right")
        assert mirrored[other] == pytest.approx(value), name
