"""`handover render-skeleton`: write each frame's skeleton image (the skeleton baseline's input) as a PNG."""

from __future__ import annotations

import io
from pathlib import Path

from PIL import Image

from handover_cli.config import SKELETON_SIZE
from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError
from handover_cli.io.store import atomic_write_bytes, ensure_dir
from handover_cli.labels.book import open_store
from handover_cli.render.skeleton_image import render_skeleton, source_size_of
from handover_cli.schemas import FrameRecord

MAX_SIZE = 4096


def skeleton_png_path(out_dir: Path, record: FrameRecord) -> Path:
    """`<out>/<video>/<frame>.png`, so a file's path is its frame key plus `.png`."""
    video = record.video_name
    if not video or Path(video).name != video or video in (".", ".."):
        raise InputError(f"frame {record.key}: video name {video!r} cannot be used as a folder name")
    return Path(out_dir) / video / f"{record.frame}.png"


def parse_source_size(text: str | None) -> tuple[int, int] | None:
    """'640x480' -> (640, 480)."""
    if text is None:
        return None
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--source-size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 640x480") from None
    if width <= 0 or height <= 0:
        raise InputError(f"--source-size {text!r}: width and height must be positive")
    return width, height


def render_skeleton_images(
    feats: Path,
    out_dir: Path,
    size: int = SKELETON_SIZE,
    source_size: str | None = None,
    reporter: Reporter = QUIET,
) -> list[Path]:
    """Render every frame of the store into `out_dir` (`source_size`: `--source-size`, WIDTHxHEIGHT); returns the
    written paths, in store order."""
    if size < 16:
        raise InputError(f"--size {size}: too small to draw on; use at least 16 pixels")
    if size > MAX_SIZE:
        raise InputError(f"--size {size}: too large; use at most {MAX_SIZE} pixels")
    frame_size = parse_source_size(source_size)
    store = open_store(Path(feats), reporter.notice)
    if not store.frames:
        raise InputError(f"{feats}: the feature store has no frames; nothing to render")
    for record in store.frames:  # fail before writing anything
        source_size_of(record, frame_size)
        skeleton_png_path(out_dir, record)
    ensure_dir(out_dir)
    written = []
    for record in reporter.track(store.frames, len(store.frames), "rendering skeletons"):
        path = skeleton_png_path(out_dir, record)
        buffer = io.BytesIO()
        Image.fromarray(render_skeleton(record, size, frame_size)).save(buffer, format="PNG")
        atomic_write_bytes(path, buffer.getvalue())
        written.append(path)
    reporter.notice(f"wrote {len(written)} skeleton images ({size}x{size}) under {out_dir}")
    return written
