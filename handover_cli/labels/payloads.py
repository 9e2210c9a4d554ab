"""The labeller's JSON API apart from HTTP: `ApiError` (every 4xx answer, as `{"error": "..."}`), the body of
`POST /api/labels` read into the pydantic model `LabelRequest` (strict, extra="forbid"), whose validation errors
become the one line the answer gives, and the answers of `GET /api/frames` and `GET /api/frame` built from a
`LabelBook`. The server (`labels.server`) does the HTTP: headers, routes, files."""

from __future__ import annotations

import json
from http import HTTPStatus
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, StrictStr, ValidationError, field_validator

from handover_cli.labels.book import LabelBook
from handover_cli.vocab import COCO_SKELETON


class ApiError(Exception):
    def __init__(self, status: HTTPStatus, message: str, headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status = status
        self.message = message
        self.headers = headers or {}


class LabelRequest(BaseModel):
    """`{"keys": [...], "label": 0|1|null}`: set (null: clear) the label of these frames; repeats count once."""

    model_config = ConfigDict(extra="forbid", strict=True)

    keys: list[StrictStr] = Field(min_length=1)
    label: Literal[0, 1] | None

    @field_validator("keys")
    @classmethod
    def _once_each(cls, keys: list[str]) -> list[str]:
        return list(dict.fromkeys(keys))

    @field_validator("label", mode="before")
    @classmethod
    def _not_a_bool(cls, label: object) -> object:
        if isinstance(label, bool):  # True == 1 to a Literal
            raise ValueError("a boolean is no label")
        return label


def label_request(raw: bytes) -> LabelRequest:
    """The request in a POST body, or an `ApiError` (400) whose line says what is wrong with it."""
    try:
        body = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ApiError(HTTPStatus.BAD_REQUEST, f"body is not valid JSON ({err})") from None
    except RecursionError:
        raise ApiError(HTTPStatus.BAD_REQUEST, "body is nested too deeply") from None
    except ValueError:  # an integer longer than Python converts (sys.get_int_max_str_digits)
        raise ApiError(HTTPStatus.BAD_REQUEST, "body is not valid JSON (a number has too many digits)") from None
    try:
        return LabelRequest.model_validate(body)
    except ValidationError as err:
        raise ApiError(HTTPStatus.BAD_REQUEST, _request_problem(err)) from None


def _request_problem(err: ValidationError) -> str:
    """The first of: not an object, unknown fields, a missing field, bad keys, a bad label."""
    errors = err.errors()
    kinds = {error["type"] for error in errors}
    if "model_type" in kinds:
        return 'body must be an object {"keys": [...], "label": 0|1|null}'
    extra = sorted(str(error["loc"][0]) for error in errors if error["type"] == "extra_forbidden")
    if extra:
        return f"unknown field{'s' * (len(extra) > 1)}: {', '.join(extra)}"
    if "missing" in kinds:
        return 'give both "keys" and "label" (null clears)'
    if any(error["loc"][0] == "keys" for error in errors):
        return '"keys" must be a non-empty list of frame keys (strings)'
    return f'"label" must be 0, 1 or null, got {json.dumps(errors[0]["input"])}'


def frames_answer(book: LabelBook) -> dict:
    """`GET /api/frames`: the dataset and every frame's key, image URL and label, in order."""
    return {
        "title": book.target.name,
        "target": str(book.target),
        "saves_to": str(book.store_path or book.audit_path),
        "has_detections": book.store is not None,
        "skeleton": [list(edge) for edge in COCO_SKELETON],
        "frames": [
            {
                "key": entry.key,
                "video": entry.video,
                "frame": entry.frame,
                "image": f"/files/{entry.image}" if entry.image else None,
                "label": entry.label,
            }
            for entry in book.entries
        ],
    }


def frame_answer(book: LabelBook, key: str) -> dict:
    """`GET /api/frame?key=K`: one frame's detections for the overlay, in the record's pixels; empty lists for a
    frames folder."""
    entry = book.index[key]
    record = book.record(key)
    detail = {"key": key, "label": entry.label, "width": None, "height": None, "status": "ok"}
    if record is None:
        return {**detail, "objects": [], "people": [], "faces": []}
    objects, people, faces = record.object_detection, record.keypoint_detection, record.head_pose_estimation
    return {
        **detail,
        "width": record.width,
        "height": record.height,
        "status": record.status,
        "objects": [
            {"box": box, "label": name, "score": score, "selected": i == objects.selected}
            for i, (box, score, name) in enumerate(zip(objects.pred_boxes, objects.scores, objects.labels, strict=True))
        ],
        "people": [
            {"box": box, "score": score, "keypoints": points, "selected": i == people.selected}
            for i, (box, score, points) in enumerate(
                zip(people.pred_boxes, people.scores, people.pred_keypoints, strict=True)
            )
        ],
        "faces": [
            {"box": face.box, "yaw": face.yaw, "pitch": face.pitch, "roll": face.roll, "selected": i == faces.selected}
            for i, face in enumerate(faces.predictions)
        ],
    }
