"""How a CSV cell names a frame, resolved to its frame key: the key itself (`<video>/<frame>`, leading zeros
allowed), the frame's file relative to the store or folder, a tail of that path that only one frame has (e.g. the
basename), or a `<video>_<frame>` file stem. A name that fits no frame, or several, gets the reason why."""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

from handover_cli.labels.report import sample, shown
from handover_cli.schemas import frame_key

MAX_FRAME_DIGITS = 18  # frame numbers fit in 64 bits; longer digit strings are no frame (and int() may refuse them)
_KEY = re.compile(rf"^(?P<video>.+)/(?P<frame>\d{{1,{MAX_FRAME_DIGITS}}})$")
_STEM_KEY = re.compile(rf"^(?P<video>.+)_(?P<frame>\d{{1,{MAX_FRAME_DIGITS}}})$")


class NameIndex:
    """The names of the frames `(key, file)` of the dataset called `target` (file None: only its key names it)."""

    def __init__(self, frames: Iterable[tuple[str, str | None]], target: str):
        self.target = target
        self.keys: set[str] = set()
        self.by_file: dict[str, str] = {}
        self.by_tail: dict[str, list[str]] = {}
        for key, file in frames:
            self.keys.add(key)
            if file is None:
                continue
            path = file.replace("\\", "/").removeprefix("./")
            self.by_file[path] = key
            parts = path.split("/")
            for start in range(1, len(parts)):
                self.by_tail.setdefault("/".join(parts[start:]), []).append(key)

    def resolve(self, text: str) -> tuple[str | None, str | None]:
        """A CSV cell -> (frame key, None) or (None, why not)."""
        if text in self.keys:
            return text, None
        key = self._numbered(_KEY.match(text))
        if key is not None:
            return key, None
        path = text.replace("\\", "/").removeprefix("./")
        if path in self.by_file:
            return self.by_file[path], None
        tails = self.by_tail.get(path, [])
        if len(tails) == 1:
            return tails[0], None
        if len(tails) > 1:
            return None, f"{shown(text)} matches {len(tails)} frames ({sample(tails)}); give the video/frame key"
        key = self._numbered(_STEM_KEY.match(Path(path).stem) if "." in Path(path).name else None)
        if key is not None:
            return key, None
        return None, f"unknown frame {shown(text)} (not in {self.target})"

    def _numbered(self, match: re.Match | None) -> str | None:
        """The key a `video`/`frame` match names, when it is one of these frames."""
        key = frame_key(match["video"], int(match["frame"])) if match else None
        return key if key in self.keys else None
