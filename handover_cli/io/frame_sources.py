"""Where frames come from — a sliced folder with its `frames.json`, a plain folder, image files, videos — planned
in order before anything is decoded, then read, hashed and decoded (by `io.images`) into RGB uint8, optionally
ahead in threads.

A file with an image extension that cannot be decoded becomes a frame with an error status, never a crash;
files in a folder that are not images are skipped and counted. Outputs stay in the pixel frame the user sees:
EXIF orientation is applied, and `width`/`height` are those of the oriented original even when a very large
image is decoded reduced (`Frame.scale` maps decoded pixels back).
"""

from __future__ import annotations

import os
import re
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from handover_cli.config import EVERY
from handover_cli.errors import InputError
from handover_cli.io.ahead import run_ahead
from handover_cli.io.images import IMAGE_EXTENSIONS, DecodeError, decode_image
from handover_cli.io.store import sha256_bytes
from handover_cli.schemas import FrameRecord, frame_key, load_frames_manifest

MANIFEST_NAME = "frames.json"
_TRAILING_NUMBER = re.compile(r"(\d+)$")


@dataclass(frozen=True)
class SliceOptions:
    """Which frames of a video input to use (the same options as `handover slice`)."""

    every: int = EVERY
    fps: float | None = None
    start: float | None = None
    end: float | None = None


@dataclass(frozen=True)
class ImageTask:
    video_name: str
    frame: int
    time_s: float | None
    path: Path
    name: str | None = None  # see FrameRecord.name

    @property
    def key(self) -> str:
        return frame_key(self.video_name, self.frame, self.name)


@dataclass(frozen=True)
class VideoTask:
    video_name: str
    path: Path
    indices: tuple[int, ...]
    options: SliceOptions
    part: bool = False  # only `indices` are wanted (a shard or a Ray block), not every frame the video yields


@dataclass
class FramePlan:
    """Every frame to process, in order, known before anything is decoded."""

    tasks: list[ImageTask | VideoTask] = field(default_factory=list)
    inputs: list[Path] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)

    def __len__(self) -> int:
        return sum(len(task.indices) if isinstance(task, VideoTask) else 1 for task in self.tasks)

    def keys(self) -> Iterator[str]:
        for task in self.tasks:
            if isinstance(task, VideoTask):
                yield from (frame_key(task.video_name, index) for index in task.indices)
            else:
                yield task.key


@dataclass
class Frame:
    """One frame's record skeleton (identity, file, hash, size, status) and its pixels.

    `rgb` is None when decoding failed (the status says why) or when `skipped` (already done, not decoded).
    `scale` is (x, y) original pixels per decoded pixel."""

    record: FrameRecord
    rgb: np.ndarray | None
    scale: tuple[float, float] = (1.0, 1.0)
    skipped: bool = False


# --- planning ------------------------------------------------------------------------------------


def _video_module():
    from handover_cli.io import video

    return video


def plan_frames(inputs: Iterable[Path], options: SliceOptions = SliceOptions()) -> FramePlan:
    """Resolve the inputs into an ordered list of frames; raise InputError for unusable inputs."""
    plan = FramePlan()
    loose_images: dict[str, Path] = {}  # image files given by name, grouped where the first one was given
    loose_at = 0
    for raw in inputs:
        path = Path(raw)
        if path.is_dir():
            plan.inputs.append(path)
            manifest = path / MANIFEST_NAME
            if manifest.is_file():
                plan.tasks.extend(_manifest_tasks(manifest))
            else:
                tasks, skipped = _folder_tasks(path)
                plan.tasks.extend(tasks)
                plan.skipped.extend(skipped)
        elif path.is_file():
            plan.inputs.append(path)
            suffix = path.suffix.lower()
            if suffix in IMAGE_EXTENSIONS:
                loose_at = loose_at if loose_images else len(plan.tasks)
                loose_images.setdefault(os.path.abspath(path), path)
            elif suffix in _video_module().VIDEO_EXTENSIONS:
                plan.tasks.append(_video_task(path, options))
            else:
                raise InputError(
                    f"{path}: not an image ({', '.join(sorted(IMAGE_EXTENSIONS))}) or a video "
                    f"({', '.join(sorted(_video_module().VIDEO_EXTENSIONS))}); give frames folders, images or videos"
                )
        elif path.exists():
            raise InputError(f"{path}: not a file or folder")
        else:
            raise InputError(f"{path}: no such file or folder")
    plan.tasks[loose_at:loose_at] = _image_tasks(list(loose_images.values()), lambda p: p.resolve().parent.name)
    plan.tasks = _drop_repeated_files(plan.tasks)
    _check_unique_keys(plan.tasks)
    if not plan.tasks:
        raise InputError(_nothing_to_do(plan))
    return plan


def _nothing_to_do(plan: FramePlan) -> str:
    names = ", ".join(str(p) for p in plan.inputs) or "the inputs"
    message = f"no frames to extract: no images or videos in {names}"
    if plan.skipped:
        example = plan.skipped[0]
        message += f" ({len(plan.skipped)} files skipped as not images, e.g. {example})"
    return message + "; give frames folders, image files or videos"


def _manifest_tasks(manifest_path: Path) -> list[ImageTask]:
    manifest = load_frames_manifest(manifest_path)
    folder = manifest_path.parent
    return [
        ImageTask(video.name, frame.index, frame.time_s, folder / frame.file)
        for video in manifest.videos
        for frame in video.frames
    ]


def _folder_tasks(folder: Path) -> tuple[list[ImageTask], list[Path]]:
    images, skipped = [], []
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(name for name in dirnames if not name.startswith("."))
        for name in sorted(filenames):
            if name.startswith("."):
                continue
            path = Path(dirpath) / name
            (images if path.suffix.lower() in IMAGE_EXTENSIONS else skipped).append(path)
    own_name = folder.resolve().name

    def video_name(path: Path) -> str:
        relative = path.parent.relative_to(folder).as_posix()
        return own_name if relative == "." else relative

    return _image_tasks(images, video_name), skipped


def _natural_key(name: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def parse_frame_index(path: Path) -> int | None:
    """The trailing number of the file stem (`a_000123.jpg` -> 123), or None."""
    match = _TRAILING_NUMBER.search(path.stem)
    return int(match.group(1)) if match else None


def _image_tasks(paths: list[Path], video_name_of: Callable[[Path], str]) -> list[ImageTask]:
    """Group by video name. A file whose name ends in a number no other file of its group ends in is keyed by that
    number, its frame index (`cam/10`); every other file by its file name (`cam/cover.png`, unique in its
    folder), its index only its place in order, after the numbered frames. Where several files end in the same
    number, the one named like most of the group keeps it (`cam_000010.png` among `cam_NNNNNN.png`, not
    `copy_000010.png`).

    So adding a file never moves another frame's key (and labels): an unnumbered one, or one repeating a number,
    gets a key of its own. A named key is never a bare number, so it cannot meet a key of the positional scheme
    older versions used for unnumbered groups (`cam/1`): old labels keyed that way stay unmatched rather than
    land on another image."""
    groups: dict[str, list[Path]] = {}
    for path in paths:
        groups.setdefault(video_name_of(path), []).append(path)
    tasks = []
    for video in sorted(groups):
        files = sorted(groups[video], key=lambda p: _natural_key(p.name))
        numbered = _numbered_files(files)
        after = max(numbered.values(), default=-1) + 1
        named = (p for p in files if p not in numbered)
        group = [ImageTask(video, index, None, path) for path, index in numbered.items()]
        group += [ImageTask(video, after + i, None, path, name=path.name) for i, path in enumerate(named)]
        tasks.extend(sorted(group, key=_by_frame))
    return tasks


def _numbered_files(files: list[Path]) -> dict[Path, int]:
    """The files of a group keyed by their trailing number: each number's only file, or of several the one whose
    name pattern (the text around the number, its digit count) most of the group shares, the first in order on a
    tie."""
    by_number: dict[int, list[Path]] = {}
    for path in files:
        number = parse_frame_index(path)
        if number is not None:
            by_number.setdefault(number, []).append(path)
    patterns = Counter(_name_pattern(path) for path in files)
    numbered = {}
    for number, holders in by_number.items():
        numbered[max(holders, key=lambda path: patterns[_name_pattern(path)])] = number  # max keeps the first
    return numbered


def _name_pattern(path: Path) -> tuple[str, int, str]:
    """`cam_000010.png` -> ("cam_", 6, ".png"): what files numbered alike share."""
    match = _TRAILING_NUMBER.search(path.stem)
    return (path.stem[: match.start()], len(match.group(1)), path.suffix) if match else (path.stem, 0, path.suffix)


def _by_frame(task: ImageTask) -> int:
    return task.frame


def _video_task(path: Path, options: SliceOptions) -> VideoTask:
    video = _video_module()
    info = video.probe_video(path)
    indices = video.select_indices(info, every=options.every, fps=options.fps, start=options.start, end=options.end)
    return VideoTask(path.stem, path, tuple(int(i) for i in indices), options)


def _drop_repeated_files(tasks: list[ImageTask | VideoTask]) -> list[ImageTask | VideoTask]:
    """The same file given twice (a folder and a file inside it) is processed once."""
    seen: set[str] = set()
    kept = []
    for task in tasks:
        where = os.path.abspath(task.path)
        if where not in seen:
            seen.add(where)
            kept.append(task)
    return kept


def _check_unique_keys(tasks: list[ImageTask | VideoTask]) -> None:
    owner: dict[str, Path] = {}
    for task in tasks:
        keys = [frame_key(task.video_name, i) for i in task.indices] if isinstance(task, VideoTask) else [task.key]
        for key in keys:
            if key in owner and owner[key] != task.path:
                raise InputError(
                    f"frame {key} comes from both {owner[key]} and {task.path}; "
                    "give inputs whose folder or video names differ"
                )
            owner[key] = task.path


# --- iterating ------------------------------------------------------------------------------------

SkipCheck = Callable[[str, str], bool]


def relative_file(path: Path, base_dir: Path) -> str:
    """`path` relative to the store's folder, with forward slashes."""
    return Path(os.path.relpath(os.path.abspath(path), os.path.abspath(base_dir))).as_posix()


def load_image_frame(task: ImageTask, base_dir: Path, skip: SkipCheck | None = None) -> Frame:
    """Read, hash and decode one image file; a failure becomes the record's status."""
    record = FrameRecord(
        video_name=task.video_name,
        frame=task.frame,
        name=task.name,
        file=relative_file(task.path, base_dir),
        time_s=task.time_s,
    )
    try:
        data = task.path.read_bytes()
    except FileNotFoundError:
        return _failed(record, "file missing")
    except OSError as err:
        return _failed(record, f"cannot read file ({err.strerror or err})")
    record.sha256 = sha256_bytes(data)
    if skip is not None and skip(record.key, record.sha256):
        return Frame(record, None, skipped=True)
    try:
        decoded = decode_image(data)
    except DecodeError as err:
        return _failed(record, str(err))
    record.width, record.height = decoded.width, decoded.height
    return Frame(record, decoded.rgb, decoded.scale)


def _failed(record: FrameRecord, reason: str) -> Frame:
    record.status = f"error: {reason}"
    return Frame(record, None)


def video_frame(
    task: VideoTask, index: int, time_s: float, rgb: np.ndarray, base_dir: Path, skip: SkipCheck | None = None
) -> Frame:
    """One decoded video frame; its hash is that of its RGB pixels (there is no file of its own)."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    height, width = rgb.shape[:2]
    record = FrameRecord(
        video_name=task.video_name,
        frame=int(index),
        file=relative_file(task.path, base_dir),
        sha256=sha256_bytes(rgb.tobytes()),
        width=width,
        height=height,
        time_s=float(time_s),
    )
    if skip is not None and skip(record.key, record.sha256):
        return Frame(record, None, skipped=True)
    return Frame(record, rgb)


def _jobs(plan: FramePlan, base_dir: Path, skip: SkipCheck | None) -> Iterator[Callable[[], Frame]]:
    """One zero-argument job per frame, in order. Video frames are decoded while iterating (a video is read
    sequentially); image files are decoded by their job."""
    for task in plan.tasks:
        if isinstance(task, ImageTask):
            yield partial(load_image_frame, task, base_dir, skip)
            continue
        video = _video_module()
        options = task.options
        frames = video.iter_video_frames(
            task.path, every=options.every, fps=options.fps, start=options.start, end=options.end
        )
        done: set[int] = set()
        wanted = set(task.indices) if task.part else None
        try:
            for index, time_s, rgb in frames:
                if wanted is not None and int(index) not in wanted:
                    continue
                done.add(int(index))
                yield partial(video_frame, task, index, time_s, rgb, base_dir, skip)
                if wanted is not None and len(done) == len(wanted):
                    frames.close()  # the rest of the video is not this part's
                    break
        except video.TruncatedVideoError as err:
            # The frames that decoded are kept; the planned ones after them are recorded as failed.
            for index in task.indices:
                if index not in done:
                    yield partial(_undecoded_video_frame, task, index, base_dir, err.decoded)


def _undecoded_video_frame(task: VideoTask, index: int, base_dir: Path, decoded: int) -> Frame:
    record = FrameRecord(video_name=task.video_name, frame=index, file=relative_file(task.path, base_dir))
    return _failed(record, f"video truncated: only its first {decoded} frames decode")


def iter_frames(
    plan: FramePlan, base_dir: Path, *, workers: int = 0, ahead: int = 8, skip: SkipCheck | None = None
) -> Iterator[Frame]:
    """Every planned frame in order. With `workers` > 0, frames are read and decoded up to `ahead` frames
    ahead in that many threads, so decoding overlaps the models and memory stays bounded.
    `skip(key, sha256)` -> True marks a frame as already done: it is hashed but not decoded."""
    jobs = _jobs(plan, base_dir, skip)
    if workers <= 0:
        for job in jobs:
            yield job()
        return
    yield from run_ahead(jobs, workers, max(1, ahead))
