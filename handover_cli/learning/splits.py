"""Train/test splits: by frame (random 80/20, class-balanced test set), the authors' own split (`paper`: each
class 80/20 at random), and by-video folds (whole videos held out, so no frame of a test video is ever
trained on; leave-one-out is one fold per video)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from handover_cli.console import plural
from handover_cli.errors import InputError
from handover_cli.schemas import FrameRecord, Split, SplitsFile

# `eval`'s record of its folds, in its -o folder: what marks a folder as eval's.
SPLITS_FILE = "splits.json"


def make_splits(
    records: Sequence[FrameRecord], split_by: str, n_splits: int, seed: int, test_fraction: float = 0.2
) -> SplitsFile:
    """`records` are the usable (status ok, labelled) frames; the result names them by key. `n_splits` and
    `test_fraction` are `EvalConfig`'s, validated there."""
    if split_by == "frame":
        splits = frame_splits(records, n_splits, seed, test_fraction)
    elif split_by == "paper":
        splits = paper_splits(records, n_splits, seed, test_fraction)
    elif split_by == "video":
        splits = video_splits(records, n_splits, seed)
        test_fraction = 1 / n_splits
    else:
        raise InputError(f"--split-by {split_by!r}: choose frame, video or paper")
    return SplitsFile(split_by=split_by, n_splits=n_splits, seed=seed, test_fraction=test_fraction, splits=splits)


def frame_splits(records: Sequence[FrameRecord], n_splits: int, seed: int, test_fraction: float) -> list[Split]:
    """Each split: a test set of n positives and n negatives drawn at random, n = test_fraction × frames / 2,
    at most half the smaller class (so training keeps both); every other frame trains."""
    keys = np.asarray([record.key for record in records])
    labels = np.asarray([record.label for record in records])
    by_class = [np.flatnonzero(labels == value) for value in (0, 1)]
    per_class = min(max(1, round(test_fraction * len(records) / 2)), *(len(members) // 2 for members in by_class))
    if per_class < 1:
        counts = ", ".join(f"{len(members)} with label {value}" for value, members in enumerate(by_class))
        raise InputError(f"too few frames for a class-balanced test set ({counts}); label more frames of each class")
    rng = np.random.default_rng(seed)
    splits = []
    for index in range(n_splits):
        test = np.zeros(len(records), dtype=bool)
        for members in by_class:
            test[rng.choice(members, size=per_class, replace=False)] = True
        splits.append(Split(index=index, train=keys[~test].tolist(), test=keys[test].tolist()))
    return splits


def paper_splits(records: Sequence[FrameRecord], n_splits: int, seed: int, test_fraction: float) -> list[Split]:
    """The authors' split (`train_MLP_localize.py`): their file holds the positive frames first and they cut it
    where those end (record 1,186 of kwan2020), splitting each block test_fraction to test at random. So: the
    frames labelled 1 and the frames labelled 0, each split at random; frames of every video sit on both sides,
    and the test set keeps the data's class balance."""
    keys = np.asarray([record.key for record in records])
    labels = np.asarray([record.label for record in records])
    rng = np.random.default_rng(seed)
    splits = []
    for index in range(n_splits):
        test = np.zeros(len(records), dtype=bool)
        for block in (np.flatnonzero(labels == 1), np.flatnonzero(labels == 0)):
            take = min(int(round(test_fraction * len(block))), max(0, len(block) - 1))
            test[rng.choice(block, size=take, replace=False)] = True
        splits.append(Split(index=index, train=keys[~test].tolist(), test=keys[test].tolist()))
    return splits


def n_videos(records: Sequence[FrameRecord]) -> int:
    return len({record.video_name for record in records})


def video_splits(records: Sequence[FrameRecord], n_splits: int, seed: int | Sequence[int]) -> list[Split]:
    """K folds over videos, stratified by each video's majority label: videos of each kind are shuffled and
    dealt round-robin to the folds; each video is a test video in exactly one split. `seed` is numpy's (an int,
    or a sequence that keeps one stream of draws apart from another)."""
    frames: dict[str, list[FrameRecord]] = defaultdict(list)
    for record in records:
        frames[record.video_name].append(record)
    if len(frames) < n_splits:
        raise InputError(
            f"{len(frames)} videos but --splits {n_splits} holds out whole videos: need at least {n_splits} videos; "
            "use fewer splits or --split-by frame"
        )
    if n_splits < 2:
        raise InputError(
            f"{plural(len(frames), 'video')} in 1 fold by video: that fold tests every video and trains on none; "
            "give --splits 2 or more (and a store of 2 or more videos), or --split-by frame"
        )
    rng = np.random.default_rng(seed)
    dealt: list[str] = []
    for majority in (0, 1):
        videos = sorted(name for name, rows in frames.items() if _majority(rows) == majority)
        dealt += [videos[i] for i in rng.permutation(len(videos))]
    fold_of = {video: position % n_splits for position, video in enumerate(dealt)}
    splits = []
    for index in range(n_splits):
        train = [record.key for record in records if fold_of[record.video_name] != index]
        test = [record.key for record in records if fold_of[record.video_name] == index]
        splits.append(Split(index=index, train=train, test=test))
    return splits


def _majority(records: Sequence[FrameRecord]) -> int:
    return int(2 * sum(record.label for record in records) >= len(records))


def check_splits(splits: SplitsFile, usable: dict[str, FrameRecord], path: Path, store_path: Path) -> None:
    """A reused splits file must name usable frames of this store only, and no frame on both sides."""
    if not splits.splits:
        raise InputError(f"{path}: holds no splits; make new ones by leaving out --splits-file")
    for split in splits.splits:
        for key in split.train + split.test:
            if key not in usable:
                raise InputError(
                    f"{path}: split {split.index} names frame {key!r}, which {store_path} does not hold "
                    "as a usable (status ok, labelled) frame; make new splits by leaving out --splits-file"
                )
        overlap = set(split.train) & set(split.test)
        if overlap:
            raise InputError(f"{path}: split {split.index} has frame {sorted(overlap)[0]!r} in both train and test")
