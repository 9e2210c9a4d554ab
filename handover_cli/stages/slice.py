"""`handover slice`: videos -> FRAMES_DIR/<stem>/<stem>_<index:06d>.<ext> + FRAMES_DIR/frames.json.

Resumable: a frame file that is already there as a whole image is kept (and listed); a video already
complete in the manifest with the same hash and selection is not decoded again. The manifest is
rewritten atomically after each video, so an interrupted or failed run leaves a valid manifest of
the videos that finished; videos of earlier runs stay in it.
"""

from __future__ import annotations

import os
from dataclasses import replace
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

from handover_cli.config import EVERY, SLICE_FORMAT, SLICE_QUALITY
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import ConfigError, InputError, OutputError
from handover_cli.io.store import atomic_write_bytes, atomic_write_json, ensure_dir, sha256_bytes, sha256_file
from handover_cli.io.video import (
    VIDEO_EXTENSIONS,
    VideoInfo,
    check_selection,
    iter_video_frames,
    probe_video,
    select_indices,
)
from handover_cli.schemas import (
    ArtifactMeta,
    FramesManifest,
    InputFile,
    ManifestFrame,
    ManifestVideo,
    load_frames_manifest,
)

MANIFEST_NAME = "frames.json"
# How each format's file ends when it was written whole (JPEG end-of-image marker, PNG IEND chunk).
_TRAILERS = {"jpg": b"\xff\xd9", "png": b"IEND\xaeB`\x82"}


def collect_videos(inputs: list[Path]) -> list[Path]:
    """Files as given, folders expanded to their video files (sorted, not recursive); one per stem."""
    if not inputs:
        raise InputError("no videos given; pass video files or folders of videos")
    videos: list[Path] = []
    for item in map(Path, inputs):
        if item.is_dir():
            found = sorted(p for p in item.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS)
            if not found:
                raise InputError(
                    f"{item}: folder holds no video files ({', '.join(sorted(VIDEO_EXTENSIONS))}); give the videos, "
                    "or the folder holding them (its sub-folders are not searched)"
                )
            videos += found
        else:
            videos.append(item)
    by_stem: dict[str, Path] = {}
    unique = []
    for video in videos:
        other = by_stem.setdefault(video.stem, video)
        if other is video:
            unique.append(video)
        elif os.path.realpath(other) != os.path.realpath(video):
            raise InputError(
                f"two videos would share the frames folder {video.stem!r}: {other} and {video}; "
                "rename one or slice them into different output folders"
            )
    return unique


def _check_format(fmt: str, quality: int) -> str:
    fmt = fmt.lower()
    if fmt not in _TRAILERS:
        raise ConfigError("format", "must be jpg or png", fmt)
    if not 1 <= quality <= 100:
        raise ConfigError("quality", "must be between 1 and 100", quality)
    return fmt


def _is_whole_image(path: Path, fmt: str) -> bool:
    """True for a file that ends as a finished image should; a torn or empty file is made again."""
    trailer = _TRAILERS[fmt]
    try:
        with open(path, "rb") as handle:
            handle.seek(0, os.SEEK_END)
            if handle.tell() < len(trailer):
                return False
            handle.seek(-len(trailer), os.SEEK_END)
            return handle.read() == trailer
    except OSError:
        return False


def _encode(rgb: np.ndarray, fmt: str, quality: int) -> bytes:
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if fmt == "jpg" else []
    ok, buffer = cv2.imencode(f".{fmt}", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise OutputError(f"cannot encode a {rgb.shape[1]}x{rgb.shape[0]} frame as {fmt}")
    return buffer.tobytes()


def frame_file(name: str, index: int, fmt: str) -> str:
    """A frame's path relative to the frames folder."""
    return f"{name}/{name}_{index:06d}.{fmt}"


class _Job:
    """One video to slice: what it is and which frames it should end up with."""

    def __init__(self, info: VideoInfo, selection: dict):
        self.info = info
        self.name = info.path.stem
        self.path = os.path.abspath(info.path)
        self.selection = selection
        self.indices = select_indices(info, **selection)
        if not self.indices:
            raise InputError(f"{info.path}: --start/--end select no frames (the video lasts {info.duration_s:.2f} s)")

    @cached_property
    def sha256(self) -> str:
        return sha256_file(self.info.path)  # on first use: after the cheap checks, a long read for a big video

    def entry(self, frame_count: int, frames: list[ManifestFrame], config: dict) -> ManifestVideo:
        info = self.info
        return ManifestVideo(
            name=self.name,
            path=self.path,
            sha256=self.sha256,
            fps=info.fps,
            frame_count=frame_count,
            width=info.width,
            height=info.height,
            config=config,
            frames=frames,
        )


def _reuse(job: _Job, old: ManifestVideo | None, out_dir: Path, fmt: str, config: dict) -> ManifestVideo | None:
    """The old manifest entry, re-hashed, when it already holds exactly this selection, all on disk."""
    if old is None or old.sha256 != job.sha256:
        return None
    # A complete earlier read knows the true frame count; select with it as the slow path would.
    wanted = select_indices(replace(job.info, frame_count=old.frame_count), **job.selection)
    files = [frame_file(job.name, index, fmt) for index in wanted]
    if [(f.index, f.file) for f in old.frames] != list(zip(wanted, files, strict=True)):
        return None
    if not all(_is_whole_image(out_dir / file, fmt) for file in files):
        return None
    frames = [frame.model_copy(update={"sha256": sha256_file(out_dir / frame.file)}) for frame in old.frames]
    # Nothing is re-encoded, so the options the files were made with stay on record.
    return job.entry(old.frame_count, frames, old.config or config)


def _slice_one(
    job: _Job, out_dir: Path, fmt: str, quality: int, overwrite: bool, config: dict, reporter: Reporter
) -> tuple[ManifestVideo, int]:
    """Decode and write the job's frames; returns its manifest entry and how many files were written."""
    ensure_dir(out_dir / job.name)
    for stale in (out_dir / job.name).glob(".*.tmp"):
        stale.unlink(missing_ok=True)  # left by a killed run; never a finished frame
    frames: list[ManifestFrame] = []
    written = 0
    reader = iter_video_frames(job.info.path, info=job.info, **job.selection)
    with reporter.progress(len(job.indices), job.name) as advance:
        for index, time_s, rgb in reader:
            file = frame_file(job.name, index, fmt)
            target = out_dir / file
            if overwrite or not _is_whole_image(target, fmt):
                data = _encode(rgb, fmt, quality)
                atomic_write_bytes(target, data)
                digest = sha256_bytes(data)
                written += 1
            else:
                digest = sha256_file(target)
            frames.append(ManifestFrame(index=index, time_s=time_s, file=file, sha256=digest))
            advance()
    frame_count = reader.decoded if reader.complete else job.info.frame_count
    return job.entry(frame_count, frames, config), written


def _existing_manifest(path: Path) -> dict[str, ManifestVideo]:
    if not path.exists():
        return {}
    return {video.name: video for video in load_frames_manifest(path).videos}


def slice_videos(
    inputs: list[Path],
    out_dir: Path,
    *,
    every: int = EVERY,
    fps: float | None = None,
    start: float | None = None,
    end: float | None = None,
    fmt: str = SLICE_FORMAT,
    quality: int = SLICE_QUALITY,
    overwrite: bool = False,
    reporter: Reporter = QUIET,
) -> FramesManifest:
    """Cut each video into frames under `out_dir` and record them in `out_dir/frames.json`.

    Everything that can be checked is checked before the first frame is written: options, each video
    (exists, decodes, has frames in the window), the output folder and any existing manifest."""
    check_selection(every, fps, start, end)
    fmt = _check_format(fmt, quality)
    selection = {"every": every, "fps": fps, "start": start, "end": end}
    config = {**selection, "format": fmt, "quality": quality}
    jobs = [_Job(probe_video(path), selection) for path in collect_videos(inputs)]
    out_dir = ensure_dir(Path(out_dir))
    manifest_path = out_dir / MANIFEST_NAME
    entries = _existing_manifest(manifest_path)
    for job in jobs:
        old = entries.get(job.name)
        if old is not None and old.sha256 != job.sha256 and not overwrite:
            raise OutputError(
                f"{manifest_path}: already holds frames of a different video named {job.name!r} ({old.path}); "
                "pass --overwrite to replace them, or choose another output folder"
            )
    manifest = FramesManifest()
    for job in jobs:
        entry = None if overwrite else _reuse(job, entries.get(job.name), out_dir, fmt, config)
        written = 0
        if entry is None:
            entry, written = _slice_one(job, out_dir, fmt, quality, overwrite, config, reporter)
        entries[job.name] = entry
        manifest = FramesManifest(
            meta=ArtifactMeta(
                config=config, inputs=[InputFile(path=video.path, sha256=video.sha256) for video in entries.values()]
            ),
            videos=list(entries.values()),
        )
        atomic_write_json(manifest_path, manifest)
        reporter.notice(
            f"{job.name}: {len(entry.frames)} frames ({written} written, {len(entry.frames) - written} already there)"
        )
    return manifest
