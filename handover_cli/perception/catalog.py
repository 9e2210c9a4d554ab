"""The models the toolkit knows, as the `models` commands and extraction see them: `build_modules` makes the
paper's three modules (not loaded yet), `list_models` reports which weights are present where, and
`fetch_models` downloads the missing ones."""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from rich.table import Table

from handover_cli.config import (
    DEFAULT_DETECTOR,
    DEFAULT_PROFILE,
    FACE_PROB,
    OBJECT_CLASSES,
    OBJECT_SCORE,
    PERSON_SCORE,
    check_profile,
)
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import HandoverError, InputError
from handover_cli.perception import weights
from handover_cli.perception.base import PerceptionModule
from handover_cli.perception.headpose import HeadPoseEstimator, Hopenet, load_hopenet_state
from handover_cli.perception.keypoint_headpose import KeypointHeadPose
from handover_cli.perception.keypoints import KeypointDetector
from handover_cli.perception.mediapipe_body import BlazePoseDetector, HandProxy, blazepose_status
from handover_cli.perception.objects import ObjectDetector, resolve_classes
from handover_cli.perception.profiles import PROFILES, YOLO_SIZE
from handover_cli.perception.yolo import YoloObjectDetector, YoloPoseDetector, load_yolo
from handover_cli.vocab import COCO_CATEGORIES


def build_modules(
    *,
    profile: str = DEFAULT_PROFILE,
    detector: str = DEFAULT_DETECTOR,
    objects: str | None = None,
    hands: bool = False,
    detector_weights: Path | None = None,
    object_classes: Sequence[str] = OBJECT_CLASSES,
    object_score: float = OBJECT_SCORE,
    person_score: float = PERSON_SCORE,
    face_prob: float = FACE_PROB,
    headpose_weights: Path | None = None,
    min_size: int | None = None,
    max_size: int | None = None,
) -> dict[str, PerceptionModule]:
    """The profile's three modules, not loaded yet: the paper's (`None` sizes keep torchvision's defaults,
    800 / 1333), realtime's BlazePose (with MediaPipe Hands if `hands`) and the hand proxy (or the detector
    `objects` names), or yolo's pair at `max_size` (default 512); both of these read head pose off the face
    keypoints."""
    chosen = PROFILES[profile]
    if chosen.objects is not None:
        imgsz = max_size or YOLO_SIZE
        blazepose = chosen.pose == "blazepose"
        keypoints = BlazePoseDetector(person_score, hands) if blazepose else YoloPoseDetector(person_score, imgsz)
        objects = objects or chosen.objects
        if objects == "hand":
            source = HandProxy(object_score)
        elif objects == "yolo11n":
            source = YoloObjectDetector(resolve_classes(object_classes, COCO_CATEGORIES), object_score, imgsz)
        else:
            source = ObjectDetector(objects, detector_weights, object_classes, object_score, min_size, max_size)
        return {"object": source, "keypoints": keypoints, "headpose": KeypointHeadPose(face_prob)}
    return {
        "object": ObjectDetector(detector, detector_weights, object_classes, object_score, min_size, max_size),
        "keypoints": KeypointDetector(person_score, min_size, max_size),
        "headpose": HeadPoseEstimator(headpose_weights, face_prob),
    }


TSV_COLUMNS = ("name", "role", "file", "size_mib", "status", "path")


def list_models(hopenet_path: Path | None = None, reporter: Reporter = QUIET) -> list[weights.WeightStatus]:
    """Each model's weights, where they are looked up and whether they are present (`handover models list`); a
    table for humans on stderr."""
    rows = [*weights.status(hopenet_path), blazepose_status()]
    table = Table(title="weights")
    table.add_column("model", no_wrap=True)
    table.add_column("status", no_wrap=True)
    table.add_column("MiB", justify="right", no_wrap=True)
    table.add_column("looked up at", overflow="fold")
    for row in rows:
        size = "" if row.size_mib is None else f"{row.size_mib:.1f}"
        state = "[green]present[/green]" if row.present else "[red]missing[/red]"
        table.add_row(row.name, state, size, row.path)
    reporter.print(table)
    return rows


def models_text(rows: Sequence[weights.WeightStatus], as_json: bool = False) -> str:
    """What `handover models list` prints on stdout: TSV with a header (or JSON)."""
    if as_json:
        return json.dumps([asdict(row) for row in rows], indent=2) + "\n"
    lines = ["\t".join(TSV_COLUMNS)]
    for row in rows:
        size = "" if row.size_mib is None else f"{row.size_mib:.3f}"
        status = "present" if row.present else "missing"
        lines.append("\t".join((row.name, row.role, row.file, size, status, row.path)))
    return "\n".join(lines) + "\n"


def fetch_models(
    names: Sequence[str] = (),
    url: str | None = None,
    hopenet_path: Path | None = None,
    reporter: Reporter = QUIET,
    profile: str | None = None,
) -> list[Path]:
    """Download the named models (default: the missing ones of `profile`, or of accurate and fast); returns the
    files now in place."""
    if names and profile is not None:
        raise InputError("--profile: names its models; give either model names or --profile")
    wanted = ("accurate", "fast") if profile is None else (check_profile(profile),)
    specs = [weights.spec(name) for name in dict.fromkeys(names)] or [  # each once, as named
        item for item in weights.SPECS.values() if set(item.profiles) & set(wanted)
    ]
    if url is not None and weights.HOPENET not in specs:
        raise InputError(
            "--url is for hopenet only, which is not among the models to fetch; name hopenet or leave --url out"
        )
    fetched = []
    for item in specs:
        path = item.path(hopenet_path if item is weights.HOPENET else None)
        if path.is_file() and not names:
            reporter.notice(f"{item.name}: present at {path}")
            continue
        reporter.notice(f"{item.name}: downloading to {path}")
        weights.fetch(
            item.name,
            url if item is weights.HOPENET else None,
            hopenet_path,
            check=functools.partial(_check_download, item, path=path),
            progress=not reporter.quiet,
        )
        fetched.append(path)
    return fetched


def _check_download(item: weights.WeightSpec, download: Path, path: Path) -> None:
    """A download that is not a loadable checkpoint (e.g. a web page) is refused rather than left to fail later;
    the file at `path`, if any, is left as it was."""
    try:
        if item is weights.HOPENET:
            load_hopenet_state(Hopenet(), download)
        else:
            load_yolo(item.name, download)
    except HandoverError as err:
        problem = str(err).removeprefix(f"{download}: ")
        kept = " and the file there left as it was" if path.is_file() else ""
        raise HandoverError(
            f"{path}: {problem}; the download was removed{kept}: fetch it by hand and pass --url or copy it"
        ) from err
