"""`handover extract ... --ray [ADDRESS]`: the same extraction, its models on Ray actors.

The driver plans the frames, opens the resumable sidecar and writes the store exactly as a local run does
(stage.py); only the batches come from elsewhere. The plan is cut into blocks of consecutive frames;
each actor loads the three modules once and runs a block through the same `process` loop a local run uses,
decoding the frames itself (so every input must be at the same path on every node: a shared filesystem).
Finished blocks stream back as they complete and go straight into the sidecar, so killing the driver loses at
most the blocks in flight. An actor that dies is restarted by Ray and its blocks retried (whole blocks, their
records come back once), up to `max_restarts` times.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from handover_cli.console import QUIET, Reporter, plural
from handover_cli.devices import resolve_device
from handover_cli.errors import HandoverError, InputError, OutputError, first_line
from handover_cli.io.frame_sources import FramePlan
from handover_cli.perception.loop import Item, default_modules, process
from handover_cli.perception.run_settings import ExtractConfig, Setup
from handover_cli.perception.shards import blocks
from handover_cli.schemas import FrameRecord
from handover_cli.stages.extract.ray_connect import CONNECT_TIMEOUT_S, connect
from handover_cli.stages.extract.stage import extract
from handover_cli.stages.extract.summary import ExtractSummary

INSTALL_HINT = (
    "--ray needs Ray, which is not installed: pip install 'handover-cli[ray]' (or pip install 'ray[client]==2.60.0')"
)
# `--ray local`: a Ray started for the command and shut down after it (Ray's own name for that is no address).
LOCAL_RAY = "local"
# Where the workers look for weights: passed on from the driver, so they load what it checked.
WEIGHT_ENV = ("TORCH_HOME", "HANDOVER_HOPENET_WEIGHTS")
# Blocks queued per actor: one running, one waiting, so an actor never idles between blocks.
IN_FLIGHT = 2
# Ray's resolution of fractional resources: a worker's CPU share is rounded down to it, so the shares fit.
RESOURCE_STEP = 1e-4


def ray_options(ray: str | None, workers: int | None, gpus_per_worker: float | None) -> RayOptions | None:
    """`--ray`, `--ray-workers` and `--ray-gpus-per-worker` as RayOptions; None without `--ray` (a local run)."""
    if ray is None:
        for flag, value in (("--ray-workers", workers), ("--ray-gpus-per-worker", gpus_per_worker)):
            if value is not None:
                raise InputError(f"{flag}: only with --ray; add --ray local (or auto, or the cluster's address)")
        return None
    return RayOptions(address=None if ray == LOCAL_RAY else ray, workers=workers, gpus_per_worker=gpus_per_worker)


def import_ray():
    try:
        import ray
    except ImportError as err:
        raise InputError(INSTALL_HINT) from err
    return ray


@dataclass(frozen=True)
class RayOptions:
    address: str | None = None  # None: a local Ray for this command; "auto": the running cluster; or ray://...
    workers: int | None = None  # default: one per GPU (gpus_per_worker each), else one per node
    gpus_per_worker: float | None = None  # default: 1 where the cluster has GPUs, else 0 (CPU actors)
    block_size: int | None = None  # frames per task; default: about four blocks per worker
    max_restarts: int = 3  # per actor, each retrying its blocks
    modules: Callable[[ExtractConfig], dict] = default_modules  # what each actor loads (tests plug in fakes)
    connect_timeout: float = CONNECT_TIMEOUT_S  # seconds to reach a cluster at an address

    def __post_init__(self):
        if self.workers is not None and not 1 <= self.workers <= 4096:
            raise InputError(f"--ray-workers {self.workers}: must be 1 to 4096")
        if self.gpus_per_worker is not None and not (0 <= self.gpus_per_worker <= 64):
            raise InputError(f"--ray-gpus-per-worker {self.gpus_per_worker}: must be 0 to 64")


class Worker:
    """One Ray actor: the three modules loaded once, then blocks of the plan through `process`."""

    def __init__(self, config: ExtractConfig, device: str, precision: str, threads: int, modules: Callable):
        torch.set_num_threads(threads)
        self.config = config
        # "cuda" on a worker is the GPU Ray gave it (CUDA_VISIBLE_DEVICES), whatever its number on the node.
        target = resolve_device(device)
        loaded = modules(config)
        for module in loaded.values():
            module.load(target, precision)
        self.setup = Setup(loaded, FramePlan(), target, precision)

    def run(self, plan: FramePlan, base_dir: str, done: dict[tuple[str, str], FrameRecord]) -> list[Item]:
        setup = replace(self.setup, plan=plan)
        batches = process(setup, self.config, Path(base_dir), QUIET, done)
        return [replace(item, rgb=None) for batch in batches for item in batch]


class RayRunner:
    """The `extract` runner on Ray; a context manager that connects (or starts a local Ray) and shuts down
    only what it started."""

    def __init__(self, options: RayOptions = RayOptions(), reporter: Reporter = QUIET):
        self.options = options
        self.reporter = reporter
        self.ray = import_ray()
        self.started = False
        self.gpus = 0.0

    def __enter__(self) -> RayRunner:
        # Ray prints its raylet's news (a worker died, a node is short of memory) on stdout, which is for the
        # command's JSON summary: while Ray runs, stdout is stderr.
        self._stdout = contextlib.redirect_stdout(sys.stderr)
        self._stdout.__enter__()
        try:
            if not self.ray.is_initialized():
                connect(self.ray, self.options.address, self.options.connect_timeout, self.reporter.notice)
                self.started = True
            self._size_workers()
        except BaseException:
            self.__exit__()
            raise
        return self

    def _size_workers(self) -> None:
        self.nodes = [node.get("Resources", {}) for node in self.ray.nodes() if node.get("Alive")]
        self.cluster_gpus = sum(node.get("GPU", 0.0) for node in self.nodes)
        requested = self.options.gpus_per_worker
        self.gpus = (1.0 if self.cluster_gpus else 0.0) if requested is None else float(requested)
        if self.gpus > self.cluster_gpus:
            raise InputError(
                f"--ray-gpus-per-worker {self.gpus:g}: the cluster has {self.cluster_gpus:g} GPUs; "
                "pass --ray-gpus-per-worker 0 for CPU workers"
            )

    def __exit__(self, *exc) -> None:
        try:
            if self.started:
                self.ray.shutdown()
        finally:
            self._stdout.__exit__(None, None, None)

    def device(self, config: ExtractConfig) -> torch.device:
        """The workers' device, decided here (the driver may have no GPU): cuda with GPUs, else the CPU."""
        wanted = "cuda" if self.gpus else "cpu"
        if config.device not in ("auto", wanted):
            raise InputError(
                f"--device {config.device}: Ray workers run on {wanted} here (--ray-gpus-per-worker {self.gpus:g}); "
                f"pass --device auto or {wanted}"
            )
        return torch.device(wanted)

    def _workers(self) -> int:
        if self.options.workers is not None:
            return self.options.workers
        if self.gpus:
            return max(1, int(self.cluster_gpus // self.gpus))
        return max(1, len(self.nodes))

    def batches(
        self, setup: Setup, config: ExtractConfig, base_dir: Path, reporter: Reporter, done: dict
    ) -> Iterator[list[Item]]:
        ray, options = self.ray, self.options
        wanted = self._workers()
        size = options.block_size or block_size(len(setup.plan), wanted, config.batch_size)
        parts = deque(blocks(setup.plan, size))
        if not parts:
            return
        count = min(wanted, len(parts))  # a worker without a block would load the models for nothing
        cpus = fit_pool(self.nodes, self.gpus, count)
        env = {name: os.environ[name] for name in WEIGHT_ENV if name in os.environ}
        actor = ray.remote(Worker).options(
            num_cpus=cpus,
            num_gpus=self.gpus,
            max_restarts=options.max_restarts,
            max_task_retries=options.max_restarts,
            runtime_env={"env_vars": env} if env else None,
        )
        sizes = sorted({len(part) for part in parts})
        share = f"{plural(cpus, 'CPU')} each"
        reporter.notice(
            f"ray: {plural(count, 'worker')} on {setup.device} ({setup.precision}, {share}), "
            f"{plural(len(parts), 'block')} of {'' if len(sizes) == 1 else 'up to '}{plural(sizes[-1], 'frame')}"
        )
        threads = max(1, int(cpus))
        workers = [
            actor.remote(config, setup.device.type, setup.precision, threads, options.modules) for _ in range(count)
        ]
        slots = deque(worker for worker in workers for _ in range(IN_FLIGHT))
        pending: dict = {}
        try:
            with reporter.progress(len(setup.plan), "extract") as advance:
                while parts or pending:
                    while parts and slots:
                        part, worker = parts.popleft(), slots.popleft()
                        keys = set(part.keys())
                        own = {pair: record for pair, record in done.items() if pair[0] in keys}
                        pending[worker.run.remote(part, str(Path(base_dir).absolute()), own)] = (worker, part)
                    [ready], _ = ray.wait(list(pending), num_returns=1)
                    worker, part = pending.pop(ready)
                    items = self._get(ready, part)
                    slots.append(worker)
                    advance(len(items))
                    yield items
        finally:
            for worker in workers:
                ray.kill(worker)

    def _get(self, ref, part: FramePlan) -> list[Item]:
        """A block's records; a worker that died more than max_restarts times, or a user error raised on a
        worker (e.g. weights missing on its node), is one line."""
        ray = self.ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as err:
            cause = getattr(err, "cause", None)
            if isinstance(cause, HandoverError):
                raise cause from None
            raise OutputError(
                f"ray: a worker failed ({first_line(cause or err)}); run the same command to resume"
            ) from None
        except ray.exceptions.RayActorError:
            raise OutputError(
                f"ray: a worker died on the block from frame {next(part.keys(), '?')} "
                f"(restarts allowed: {self.options.max_restarts}); "
                "the finished frames are kept: run the same command to resume"
            ) from None


def fit_pool(nodes: Sequence[dict[str, float]], gpus: float, count: int) -> float:
    """The CPUs each of `count` workers of `gpus` GPUs asks for, so that all of them are placed on `nodes` (each
    node's Ray resources) at once; one line when they cannot be."""
    cpus = [node.get("CPU", 0.0) for node in nodes]
    slots = [int(node.get("GPU", 0.0) / gpus + 1e-9) if gpus else None for node in nodes]
    share = fit_workers(cpus, slots, count)
    if share is not None:
        return share
    if not gpus:
        raise InputError(
            f"--ray-workers {count}: the cluster's {plural(sum(cpus), 'CPU')} cannot hold {plural(count, 'worker')}"
        )
    room = sum(slot for slot, cpu in zip(slots, cpus, strict=True) if cpu > 0)
    if not room:
        most = max((node.get("GPU", 0.0) for node in nodes), default=0.0)
        raise InputError(
            f"--ray-gpus-per-worker {gpus:g}: no node has that many GPUs (the most on one node: {most:g}); "
            "pass a smaller value, or 0 for CPU workers"
        )
    raise InputError(
        f"--ray-workers {count}: the cluster has room for {plural(room, 'worker')} of {plural(gpus, 'GPU')} each; "
        f"pass --ray-workers {room}, or a smaller --ray-gpus-per-worker"
    )


def fit_workers(cpus: Sequence[float], slots: Sequence[int | None], count: int) -> float | None:
    """The most CPUs (a multiple of RESOURCE_STEP) each of `count` workers can ask for so that all of them are
    placed at once: node i holds cpus[i] // share of them, and at most slots[i] (its GPUs' room; None: no limit).
    None when no share fits. Asking for more than fits would leave a worker waiting for ever."""

    def room(share: float) -> int:
        return sum(
            min(int(cpu / share + 1e-9), count if slot is None else slot) for cpu, slot in zip(cpus, slots, strict=True)
        )

    # The best share is one node's CPUs split k ways (rounded down to Ray's step); room shrinks as shares grow.
    shares = sorted({math.floor(cpu / k / RESOURCE_STEP) * RESOURCE_STEP for cpu in cpus for k in range(1, count + 1)})
    shares = [share for share in shares if share > 0]
    low, high = 0, len(shares)
    while low < high:
        middle = (low + high) // 2
        if room(shares[middle]) >= count:
            low = middle + 1
        else:
            high = middle
    return round(shares[low - 1], 4) if low else None


def block_size(frames: int, workers: int, batch_size: int) -> int:
    """About four blocks per worker (so a slow worker delays little), whole batches, at most 16 batches."""
    size = math.ceil(frames / (4 * workers))
    return min(16, max(1, math.ceil(size / batch_size))) * batch_size


def extract_on_ray(
    inputs: Sequence[Path],
    output: Path,
    config: ExtractConfig,
    options: RayOptions = RayOptions(),
    *,
    overwrite: bool = False,
    reporter: Reporter = QUIET,
) -> ExtractSummary:
    """`extract` with the models on Ray workers; the store, sidecar and summary are a local run's."""
    with RayRunner(options, reporter) as runner:
        modules = options.modules(config)  # the driver checks their weights and records them, unloaded
        return extract(inputs, output, config, overwrite=overwrite, reporter=reporter, modules=modules, runner=runner)
