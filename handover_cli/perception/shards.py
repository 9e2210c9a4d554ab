"""Cutting a frame plan into parts: `--shard K/N` for any scheduler, and the blocks Ray workers take.

A shard is chosen by frame key alone (sha256 of the key, modulo N), so every machine, run and Python agrees
on it whatever the order the inputs are listed in; the N shards of a plan cover it exactly once.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable, Iterable
from dataclasses import replace

from handover_cli.errors import InputError
from handover_cli.io.frame_sources import FramePlan, ImageTask, VideoTask
from handover_cli.io.store import sha256_bytes
from handover_cli.schemas import FrameRecord, frame_key

_SHARD = re.compile(r"([0-9]+)/([0-9]+)")
MAX_SHARDS = 100_000


def parse_shard(text: str) -> tuple[int, int]:
    """`K/N` -> (K, N), 1 <= K <= N."""
    match = _SHARD.fullmatch(text.strip())
    if not match:
        raise InputError(f"--shard {text}: give K/N, e.g. 1/4 for the first of 4 shards")
    k, n = int(match.group(1)), int(match.group(2))
    if not 1 <= n <= MAX_SHARDS or not 1 <= k <= n:
        raise InputError(f"--shard {text}: K must be 1 to N and N 1 to {MAX_SHARDS}")
    return k, n


def shard_of_key(key: str, shards: int) -> int:
    """The shard (1..shards) a frame key belongs to; stable across runs, machines and Python versions."""
    return int.from_bytes(hashlib.sha256(key.encode("utf-8")).digest()[:8], "big") % shards + 1


def select(plan: FramePlan, keep: Callable[[str], bool]) -> FramePlan:
    """The frames of `plan` whose key `keep`s, in plan order; a video keeps its task with fewer indices."""
    tasks: list[ImageTask | VideoTask] = []
    for task in plan.tasks:
        if isinstance(task, ImageTask):
            if keep(task.key):
                tasks.append(task)
            continue
        indices = tuple(i for i in task.indices if keep(frame_key(task.video_name, i)))
        if indices == task.indices:
            tasks.append(task)
        elif indices:
            tasks.append(replace(task, indices=indices, part=True))
    return FramePlan(tasks=tasks, inputs=list(plan.inputs), skipped=list(plan.skipped))


def shard_plan(plan: FramePlan, shard: str) -> FramePlan:
    k, n = parse_shard(shard)
    return select(plan, lambda key: shard_of_key(key, n) == k)


def blocks(plan: FramePlan, size: int) -> list[FramePlan]:
    """`plan` cut into consecutive parts of `size` frames (the last may be shorter)."""
    keys = list(plan.keys())
    return [select(plan, set(keys[start : start + size]).__contains__) for start in range(0, len(keys), size)]


def plan_order(plan: FramePlan) -> dict[str, object]:
    """What a shard store keeps of the whole plan so that `merge` can put its frames back in plan order."""
    return {"frames": len(plan), "videos": list(dict.fromkeys(task.video_name for task in plan.tasks))}


def folder_hash(records: Iterable[FrameRecord], prefix: str) -> str:
    """A frames folder without a manifest, as an input: the hash of its frames' sorted `file sha256` lines."""
    lines = sorted(f"{r.file} {r.sha256}\n" for r in records if r.file and r.file.startswith(prefix))
    return sha256_bytes("".join(lines).encode())
