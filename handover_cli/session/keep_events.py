"""`predict --keep-events DIR` (files and live): around each `handover_start`, the frames and their detections from
`KEEP_BEFORE_S` before to `KEEP_AFTER_S` after, kept as a small feature store of their own, for a person to mark
offer or not with `handover label` and for `train` to learn from beside its base store.

DIR/<video>_<frame>.json is one clip (`FeatureStore` whose `meta.clip` names its input, video, event frame and
time), its frames' images beside it in DIR/<video>_<frame>/ (JPEG, so the labeller shows the picture; a frame
without one shows its skeleton), every label left unset. Frames keep their keys, so a clip's frames follow one
another as they did in their video.
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from handover_cli.io.store import atomic_write_bytes, atomic_write_json, ensure_dir, sha256_bytes, store_lock
from handover_cli.schemas import ArtifactMeta, ClipSource, FeatureStore, FrameRecord, OnsetEvent, StoreMeta, now_iso

# A person's reach for the object starts about a second or two before a model turns on, and what follows the start
# shows whether it was an offer.
KEEP_BEFORE_S = 3.0
KEEP_AFTER_S = 2.0
_EPSILON_S = 1e-6  # times are rounded: a frame 3 s before the event is in its clip
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass
class _Clip:
    event: OnsetEvent
    frames: list[tuple[FrameRecord, bytes | None]]


@dataclass
class _Video:
    recent: deque = field(default_factory=deque)  # (record, JPEG) of the last KEEP_BEFORE_S seconds
    open: list[_Clip] = field(default_factory=list)


class EventKeeper:
    """Collects each video's recent frames; writes a clip once `after_s` has passed its event (or its input ended)."""

    def __init__(self, folder: Path, before_s: float = KEEP_BEFORE_S, after_s: float = KEEP_AFTER_S):
        self.folder = Path(folder)
        self.before_s, self.after_s = before_s, after_s
        self.meta = StoreMeta()
        self.source = ""
        self.written: list[Path] = []
        self._videos: dict[str, _Video] = {}
        ensure_dir(self.folder)

    def next_input(self, source: str, meta: StoreMeta | None = None) -> None:
        """The frames that follow come from `source`, whose detections `meta` describes (a store's own)."""
        self.close()
        self.source = source
        self.meta = meta if meta is not None else StoreMeta()

    def add(self, record: FrameRecord, image: np.ndarray | None, event: OnsetEvent | None) -> None:
        """One frame of a video, in order, with its RGB image (None: none kept) and the event it caused."""
        if record.time_s is None:
            return
        now, video = record.time_s, self._videos.setdefault(record.video_name, _Video())
        jpeg = _jpeg(image)  # a few seconds of raw 1080p frames would be hundreds of megabytes
        video.recent.append((record, jpeg))
        while now - video.recent[0][0].time_s > self.before_s + _EPSILON_S:
            video.recent.popleft()
        for clip in video.open:
            clip.frames.append((record, jpeg))
        if event is not None and event.event == "handover_start":
            video.open.append(_Clip(event, list(video.recent)))
        for clip in [clip for clip in video.open if now >= (clip.event.time or 0.0) + self.after_s - _EPSILON_S]:
            video.open.remove(clip)
            self._write(clip)

    def close(self) -> None:
        """The input is over: its clips still open are written with the frames they have."""
        for video in self._videos.values():
            for clip in video.open:
                self._write(clip)
        self._videos.clear()

    def _write(self, clip: _Clip) -> None:
        event = clip.event
        stem = f"{_UNSAFE.sub('_', event.video_name)}_{event.frame:06d}"
        path = self.folder / f"{stem}.json"
        ensure_dir(self.folder / stem)
        frames = [self._frame(record, jpeg, stem) for record, jpeg in clip.frames]
        meta = self.meta.model_copy(
            update={
                "clip": ClipSource(
                    source=self.source,
                    video_name=event.video_name,
                    frame=event.frame,
                    time_s=event.time,
                    before_s=self.before_s,
                    after_s=self.after_s,
                ),
                "store_id": None,
                "inputs": [],
                "created_at": now_iso(),
                "command": ArtifactMeta().command,
            }
        )
        with store_lock(path):
            atomic_write_json(path, FeatureStore(meta=meta, frames=frames))
        self.written.append(path)

    def _frame(self, record: FrameRecord, jpeg: bytes | None, stem: str) -> FrameRecord:
        file = f"{stem}/{record.frame:06d}.jpg" if jpeg is not None else None
        if file is not None:
            atomic_write_bytes(self.folder / file, jpeg)
        sha = sha256_bytes(jpeg) if jpeg is not None else None
        return FrameRecord.model_validate({**record.model_dump(), "file": file, "sha256": sha, "label": None})


def _jpeg(image: np.ndarray | None) -> bytes | None:
    if image is None:
        return None
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
    return data.tobytes() if ok else None
