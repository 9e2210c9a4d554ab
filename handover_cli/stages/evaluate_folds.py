"""The fits of `handover eval`: one per representation × method × split, each on that split's training frames,
scored on its test frames and, by stream, deciding its test videos' streams. `--jobs` runs them side by side in
forked worker processes; every fit is seeded and single-threaded, so the numbers do not depend on how many.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handover_cli.console import QUIET, Reporter
from handover_cli.errors import InputError, OutputError
from handover_cli.learning.fitting import fit_method
from handover_cli.learning.methods import IMAGE_METHODS
from handover_cli.learning.windows import WindowedPredictor
from handover_cli.schemas import BudgetChoice, FrameRecord, SplitsFile, StreamOutcome, TrainConfig
from handover_cli.stages.evaluate_streams import Trace, budget_streams, fold_streams

# Leaving whole videos out: these results also get a per-video table and a bootstrap interval over videos.
BY_VIDEO = ("video", "stream")
# Workers are forked, so they share the loaded store instead of each reading and pickling it; where the platform
# cannot fork (Windows; macOS, where forking is unsafe), the fits run one after another.
# How long stopped workers get to end on SIGTERM before they are killed.
STOP_GRACE_S = 2.0
FORK = multiprocessing.get_context("fork") if "fork" in multiprocessing.get_all_start_methods() else None
_PLAN = None  # a worker's Plan, inherited through the fork (`_start_worker`)


@dataclass
class Fold:
    """One fit's results: its test frames' probabilities, its decision, and by stream its streams judged (their
    traces kept for the first split only, which `streams.png` draws) and judged under each budget's choice."""

    probabilities: np.ndarray
    fitted: TrainConfig
    streams: list[StreamOutcome]
    traces: list[Trace]
    points: list[tuple[BudgetChoice, list[StreamOutcome]]]


@dataclass
class Plan:
    """What every fit reads. Forked workers inherit it, so it is never pickled."""

    configs: Sequence[TrainConfig]
    splits: SplitsFile
    by_key: dict[str, FrameRecord]
    store_path: Path


def available_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run_folds(plan: Plan, jobs: int, reporter: Reporter) -> list[list[Fold]]:
    """Every fit of `plan`, as folds[config][split]. `jobs` processes (0: one per CPU); fits that train on torch
    with more than one thread or on a GPU (the image methods, `--device` other than cpu) stay in this process."""
    tasks = [(job, split) for job in range(len(plan.configs)) for split in range(len(plan.splits.splits))]
    forked = [task for task in tasks if _forkable(plan.configs[task[0]])]
    workers = min(jobs or available_cpus(), len(forked)) if FORK is not None else 1
    if workers < 2:
        forked = []
    inline = [task for task in tasks if task not in forked]
    done: dict[tuple[int, int], Fold] = {}
    pool = None
    if forked:
        pool = ProcessPoolExecutor(workers, mp_context=FORK, initializer=_start_worker, initargs=(plan,))
    finished = False
    try:
        # The first submit forks every worker (the fork context does not add them later), before the progress
        # display starts its thread.
        futures = {pool.submit(_forked_fold, task): task for task in forked} if pool else {}
        with reporter.progress(len(tasks), f"eval by {plan.splits.split_by}", unit="fits") as advance:
            for task in inline:
                done[task] = fit_fold(plan, *task)
                advance()
            for future in as_completed(futures):
                done[futures[future]] = _forked_result(future)
                advance()
        finished = True
    finally:
        if pool is not None:
            _stop(pool, finished)
    return [[done[(job, split)] for split in range(len(plan.splits.splits))] for job in range(len(plan.configs))]


def fit_fold(plan: Plan, job: int, index: int) -> Fold:
    """Fit config `job` on split `index`'s training frames and score its test frames."""
    splits, split = plan.splits, plan.splits.splits[index]
    base = plan.configs[job]
    train = [plan.by_key[key] for key in split.train]
    test = [plan.by_key[key] for key in split.test]
    # Each split its own seed, all derived from the one recorded seed; by video, early stopping (when on) also holds
    # out whole videos, so it picks the epoch that carries over to unseen people. The fit sees the training frames
    # only: every choice it makes is made without the test fold.
    config = base.model_copy(update={"seed": base.seed + split.index, "val_split_by": _val_split_by(splits.split_by)})
    try:
        predictor = fit_method(train, config, plan.store_path, QUIET)
    except InputError as err:
        name = f"{base.representation} / {base.method}"
        raise InputError(f"{splits.split_by} split {split.index}, {name}: {err}") from err
    streams, traces, points = [], [], []
    if splits.split_by == "stream":
        streams, traces = fold_streams(predictor, test, split.index, splits.seed)
        points = budget_streams(predictor, test, split.index, splits.seed, streams)
    return Fold(
        probabilities=_test_probabilities(predictor, test, splits.split_by),
        fitted=predictor.config,
        streams=streams,
        traces=traces if index == 0 else [],
        points=points,
    )


def _forked_fold(task: tuple[int, int]) -> tuple[Fold | None, str | None]:
    """A fit in a worker. An error the user can fix comes back as its line, for this process to raise."""
    try:
        return fit_fold(_PLAN, *task), None
    except InputError as err:
        return None, str(err)


def _forked_result(future) -> Fold:
    try:
        fold, error = future.result()
    except BrokenProcessPool:
        raise OutputError(
            "eval: a worker process died while fitting (killed, or out of memory?); run again with fewer --jobs "
            "(--jobs 1 fits in this process)"
        ) from None
    if error is not None:
        raise InputError(error)
    return fold


def _stop(pool: ProcessPoolExecutor, finished: bool) -> None:
    """After an error or Ctrl-C the running fits are stopped, not waited for (Python 3.14's `terminate_workers`;
    before it, by hand). A worker that outlives SIGTERM for `STOP_GRACE_S` (it inherited a handler, as from a
    process where Ray or a service set one) is killed: the pool's shutdown would otherwise wait for it forever."""
    if not finished:
        processes = list(pool._processes.values())
        for process in processes:
            process.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        for process in processes:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
    pool.shutdown(wait=True, cancel_futures=True)


def _start_worker(plan: Plan) -> None:
    """A worker keeps the plan it was forked with (not pickled: forked processes take their arguments as they
    are). Ctrl-C reaches the whole process group: the command stops the workers, which need not hear it."""
    global _PLAN
    _PLAN = plan
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _forkable(config: TrainConfig) -> bool:
    return config.method not in IMAGE_METHODS and config.device == "cpu"


def _test_probabilities(predictor, test: list[FrameRecord], split_by: str) -> np.ndarray:
    """By frame (and the authors' split) a test frame's window holds test frames only: the training frames between
    them are near-duplicates the model has fitted, whose in-sample probabilities would carry their labels in."""
    if split_by in BY_VIDEO or not isinstance(predictor, WindowedPredictor):
        return predictor.predict_proba(test)
    return predictor.predict_within(test)


def _val_split_by(split_by: str) -> str:
    return "video" if split_by in BY_VIDEO else "frame"
