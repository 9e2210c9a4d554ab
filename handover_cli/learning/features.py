"""Feature vectors from feature-store records: the registry of representations (the paper's two, the authors'
code variants, and ours from `body_features`), each of which takes the extras of `extra_features` (`BASE+EXTRA`),
the feature matrix, the no-object rule and which perception module each column comes from.

Features come from the store's raw detections and its `selected` indices (object, person, face), so a new
representation never needs a re-extraction.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from handover_cli.errors import InputError
from handover_cli.learning.body_features import (
    ANGLES,
    GEOMETRY_NAMES,
    INVARIANT_NAMES,
    NORMALISED_NAMES,
    geometry,
    invariant,
    normalised,
)
from handover_cli.learning.detections import KEYPOINTS, has_object, head_angles, object_box, upper_body_points
from handover_cli.learning.extra_features import EXTRAS
from handover_cli.schemas import FrameRecord
from handover_cli.vocab import UPPER_BODY

# The paper's value for "no head pose" (no face, or no object in the frame).
ANGLE_SENTINEL = -999.0


def _paper(record: FrameRecord, relative: bool, corner: bool) -> list[float]:
    """The paper's features (`corner=False`) or the authors' code's (`corner=True`: top-left corner, x1 y1 x2 y2)."""
    n_object = 1 if relative else 4
    box = object_box(record)
    if box is None:
        return [0.0] * (n_object + 2 * len(UPPER_BODY)) + [ANGLE_SENTINEL] * 3
    x1, y1, x2, y2 = box
    reference = (x1, y1) if corner else ((x1 + x2) / 2, (y1 + y2) / 2)
    if relative:
        head = [1.0]
    elif corner:
        head = [x1, y1, x2, y2]
    else:
        head = [reference[0], reference[1], x2 - x1, y2 - y1]
    points = upper_body_points(record)
    if points is None:
        body = [0.0] * (2 * len(UPPER_BODY))
    else:
        body = (points - np.asarray(reference) if relative else points).ravel().tolist()
    angles = head_angles(record) or [ANGLE_SENTINEL] * 3
    return head + body + angles


def _paper_names(relative: bool, corner: bool) -> list[str]:
    if relative:
        head = ["object_present"]
        suffix = ("dx", "dy")
    else:
        head = (
            ["object_x1", "object_y1", "object_x2", "object_y2"]
            if corner
            else ["object_cx", "object_cy", "object_w", "object_h"]
        )
        suffix = ("x", "y")
    return head + [f"{name}_{axis}" for name in KEYPOINTS for axis in suffix] + list(ANGLES)


# What `--without MODULE` (choices.MODULES) removes: the columns computed from that module's output. A column
# that combines two modules (keypoints relative to the object) goes with the object; the no-object rule is a
# switch of its own.
def feature_module(name: str) -> str:
    """The perception module whose output a column is computed from (one of MODULES)."""
    if name.endswith("confidence"):
        return "confidences"
    if name.startswith("face_") or name.split("_")[0] in ("yaw", "pitch", "roll", "abs"):
        return "head-pose"
    keypoint_to_object = any(name.startswith(f"{keypoint}_d") for keypoint in KEYPOINTS)
    return "object" if "object" in name or keypoint_to_object else "keypoints"


@dataclass(frozen=True)
class Representation:
    name: str
    names: list[str]
    compute: Callable[[FrameRecord], list[float]]
    camera_invariant: bool = False
    fields: tuple[str, ...] = ()  # the keypoint_detection fields its extras read


def _paper_representation(name: str, relative: bool, corner: bool) -> Representation:
    return Representation(name, _paper_names(relative, corner), lambda r: _paper(r, relative, corner))


REPRESENTATIONS: dict[str, Representation] = {
    rep.name: rep
    for rep in [
        Representation("geometry", list(GEOMETRY_NAMES), geometry, camera_invariant=True),
        Representation("invariant", list(INVARIANT_NAMES), invariant, camera_invariant=True),
        _paper_representation("relative", relative=True, corner=False),
        _paper_representation("absolute", relative=False, corner=False),
        _paper_representation("relative-kwan2020", relative=True, corner=True),
        _paper_representation("absolute-kwan2020", relative=False, corner=True),
        Representation("normalised", list(NORMALISED_NAMES), normalised),
    ]
}


def get_representation(name: str) -> Representation:
    """A registered representation, or one with extras: `BASE+EXTRA[+EXTRA]`, its columns the base's then each
    extra's (in `EXTRAS`' order, whatever order they are named in)."""
    base, *extras = name.split("+")
    if base not in REPRESENTATIONS:
        raise InputError(f"unknown representation {name!r}; choose from {', '.join(REPRESENTATIONS)}, all")
    unknown = [extra for extra in extras if extra not in EXTRAS]
    if unknown or len(set(extras)) != len(extras):
        problem = f"unknown extra {unknown[0]!r}" if unknown else "an extra named twice"
        raise InputError(
            f"representation {name!r}: {problem}; add extras to a representation as NAME+{'+'.join(EXTRAS)}"
        )
    if not extras:
        return REPRESENTATIONS[base]
    chosen = [extra for extra in EXTRAS.values() if extra.name in extras]
    key = "+".join([base, *(extra.name for extra in chosen)])
    if key not in _COMPOSED:
        rep = REPRESENTATIONS[base]
        _COMPOSED[key] = Representation(
            key,
            rep.names + [column for extra in chosen for column in extra.names],
            lambda record: rep.compute(record) + [value for extra in chosen for value in extra.compute(record)],
            fields=tuple(extra.field for extra in chosen),
        )
    return _COMPOSED[key]


_COMPOSED: dict[str, Representation] = {}


# What the image methods record as their representation: they read the frames' pixels, no feature columns.
IMAGE_REPRESENTATION = "image"


def check_fields(representation: str, records: Sequence[FrameRecord], source: str) -> None:
    """The store fields a representation's extras read are in `records` (those of `source`, a store) where they
    hold a person: else one line naming the store, the field and how to get it. A store of an older profile has
    none of them; one where nobody was found gives each extra its presence flag 0, as it should. The image
    methods' representation reads pixels, no field."""
    if representation == IMAGE_REPRESENTATION:
        return
    rep = get_representation(representation)
    people = [record.keypoint_detection for record in records if record.keypoint_detection.pred_keypoints]
    for field in rep.fields:
        if people and not any(getattr(detection, field) for detection in people):
            extra = next(extra.name for extra in EXTRAS.values() if extra.field == field)
            raise InputError(
                f"{source}: representation {rep.name} reads keypoint_detection.{field}, which none of its frames "
                f"holds; re-extract it with `handover extract --profile realtime`, or leave out +{extra}"
            )


# Feature rows kept by the detections they were computed from (a representation reads nothing else; a stream's
# copy of a record shares its detections), so the repeated fits of eval and the streams of one store compute each
# row once. An entry holds its detections, so their ids are not reused while it is kept; records are never changed
# in place once read (a writer makes a new record).
CACHED_ROWS = 50_000
_ROWS: dict[tuple, tuple[tuple, np.ndarray]] = {}


def feature_matrix(records: Sequence[FrameRecord], representation: str) -> tuple[np.ndarray, list[str]]:
    """float32 [n, d] features of `records` and the d column names."""
    rep = get_representation(representation)
    matrix = np.empty((len(records), len(rep.names)), dtype=np.float32)
    for index, record in enumerate(records):
        parts = (record.object_detection, record.keypoint_detection, record.head_pose_estimation)
        key = (rep.name, *map(id, parts))
        if key not in _ROWS:
            with np.errstate(over="ignore"):  # an overflow is reported just below, naming the frame
                _ROWS[key] = (parts, np.asarray(rep.compute(record), dtype=np.float32))
        matrix[index] = _ROWS[key][1]
    while len(_ROWS) > CACHED_ROWS:
        del _ROWS[next(iter(_ROWS))]
    bad = np.argwhere(~np.isfinite(matrix))
    if len(bad):
        # Finite store values too large for float32 (or squared in a distance) overflow; never fit or predict on them.
        row, column = bad[0]
        raise InputError(
            f"frame {records[row].key}: feature {rep.names[column]} is not finite; its detections hold numbers too "
            "large to compute with, re-run `handover extract` on it"
        )
    return matrix, list(rep.names)


def object_mask(records: Sequence[FrameRecord]) -> np.ndarray:
    return np.fromiter((has_object(record) for record in records), dtype=bool, count=len(records))


def training_labels(records: Sequence[FrameRecord], no_object_rule: bool) -> np.ndarray:
    """Labels to fit: the stored labels, with no-object frames as negatives under the no-object rule."""
    labels = np.asarray([record.label for record in records], dtype=np.float32)
    if no_object_rule:
        labels[~object_mask(records)] = 0.0
    return labels


def training_weights(records: Sequence[FrameRecord]) -> np.ndarray | None:
    """Each frame's weight in a fit: 1, or a kept clip's hard negative's `--hard-negative-weight` (set by `train`);
    None when every frame weighs 1, so that a fit without clips is the same, bit for bit, as before weights."""
    weights = np.asarray([record.weight for record in records], dtype=np.float32)
    return weights if (weights != 1).any() else None


def apply_no_object_rule(probabilities: np.ndarray, records: Sequence[FrameRecord], no_object_rule: bool) -> np.ndarray:
    """Probability 0 wherever no object was detected (the paper's rule), when the rule is on."""
    if not no_object_rule:
        return probabilities
    return np.where(object_mask(records), probabilities, 0.0).astype(probabilities.dtype)
