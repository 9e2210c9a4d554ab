"""`handover eval --jobs N`: fits side by side in forked processes, with the numbers of one process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handover_cli.config import EvalOptions
from handover_cli.dev.synthetic import synthetic_store, write_store
from handover_cli.errors import InputError
from handover_cli.learning.methods import BARE_FITS
from handover_cli.schemas import Metrics
from handover_cli.stages import evaluate_folds
from handover_cli.stages.evaluate import evaluate

ROOT = Path(__file__).resolve().parents[1]
needs_fork = pytest.mark.skipif(evaluate_folds.FORK is None, reason="this platform cannot fork: fits run in turn")


def results(path: Path) -> list[dict]:
    return [result.model_dump() for result in Metrics.model_validate_json(path.read_text()).results]


# whole evals in 1 and 3 processes (15 s for both protocols): behind `slow`, as eval's other end-to-end runs are
@pytest.mark.slow
@needs_fork
@pytest.mark.parametrize(
    "split_by,methods,overrides", [("stream", ["hgb"], {}), ("frame", ["mlp", "logreg"], {"epochs": 5})]
)
def test_any_number_of_jobs_gives_the_same_metrics(tmp_path, split_by, methods, overrides):
    store = write_store(synthetic_store(8, 15, seed=3), tmp_path / "feats.json")
    for jobs in (1, 3):  # in order, and a worker per fold (more than the 2 cores CI has)
        options = EvalOptions(split_by=split_by, splits=3, method=methods, jobs=jobs)
        evaluate(store, tmp_path / f"j{jobs}", options, overrides=overrides)
    one = results(tmp_path / "j1" / "metrics.json")
    assert one and results(tmp_path / "j3" / "metrics.json") == one
    if split_by == "stream":
        assert one[1]["streams"]["n_streams"] > 0
        assert (tmp_path / "j3" / "streams.png").is_file()


@needs_fork
def test_a_fit_that_fails_in_a_worker_is_the_same_one_line(tmp_path, cli, monkeypatch):
    store = write_store(synthetic_store(6, 10, seed=1), tmp_path / "feats.json")
    original = BARE_FITS["logreg"]

    def fails_on_split_1(records, config, store_dir, reporter):
        if config.seed == 1:  # split 1 of seed 0; forked workers inherit this patch
            raise InputError("nothing to learn here")
        return original(records, config, store_dir, reporter)

    monkeypatch.setitem(BARE_FITS, "logreg", fails_on_split_1)
    lines = []
    for jobs in ("1", "2"):
        result = cli(
            "--quiet", "eval", store, "-o", tmp_path / jobs, "--method", "logreg", "--window", "1", "--jobs", jobs
        )
        assert result.exit_code == 1
        lines.append(result.stderr.strip().splitlines())
    assert lines[0] == lines[1] == ["error: frame split 1, geometry / logreg: nothing to learn here"]


@needs_fork
def test_a_worker_that_dies_is_one_line_not_a_hang(tmp_path, cli, monkeypatch):
    store = write_store(synthetic_store(6, 10, seed=1), tmp_path / "feats.json")
    original, parent = BARE_FITS["logreg"], os.getpid()

    def killed_on_split_2(records, config, store_dir, reporter):
        if config.seed == 2 and os.getpid() != parent:  # as the kernel's out-of-memory killer would
            os.kill(os.getpid(), signal.SIGKILL)
        return original(records, config, store_dir, reporter)

    monkeypatch.setitem(BARE_FITS, "logreg", killed_on_split_2)
    argv = ["--quiet", "eval", store, "-o", tmp_path / "run", "--method", "logreg", "--window", "1", "--jobs", "2"]
    result = cli(*argv)
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines() == [
        "error: eval: a worker process died while fitting (killed, or out of memory?); run again with fewer --jobs "
        "(--jobs 1 fits in this process)"
    ]
    assert not (tmp_path / "run" / "metrics.json").exists()


@needs_fork
def test_a_worker_deaf_to_sigterm_is_killed_when_another_fit_breaks(tmp_path, monkeypatch):
    store = write_store(synthetic_store(6, 10, seed=1), tmp_path / "feats.json")
    deaf, finished = tmp_path / "deaf", tmp_path / "finished"

    def deaf_or_broken(records, config, store_dir, reporter):
        if config.seed == 0:  # a fit stuck where SIGTERM is not heard (native code, an inherited handler)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            deaf.touch()
            time.sleep(30)
            finished.touch()
        for _ in range(200):
            if deaf.exists():
                break
            time.sleep(0.05)
        raise RuntimeError("a bug in a fit")

    monkeypatch.setitem(BARE_FITS, "logreg", deaf_or_broken)
    with pytest.raises(RuntimeError, match="a bug in a fit"):
        evaluate(store, tmp_path / "run", EvalOptions(method=["logreg"], jobs=2), overrides={"window": 1})
    assert deaf.exists() and not finished.exists()  # stopped, not waited for


def test_negative_jobs_is_one_line(tmp_path, cli):
    store = write_store(synthetic_store(4, 5), tmp_path / "feats.json")
    result = cli("eval", store, "-o", tmp_path / "run", "--jobs", "-1")
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines() == ["error: --jobs -1: must not be negative"]
    assert not (tmp_path / "run").exists()


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(word) for word in path.read_text().split()] if path.exists() else []


def _gone(pid: int) -> bool:
    status = Path(f"/proc/{pid}/status")
    try:
        return "\nState:\tZ" in status.read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True


@needs_fork
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads a process's children from Linux's /proc")
@pytest.mark.slow  # a subprocess eval whose workers start and are stopped: ~13 s
def test_ctrl_c_stops_the_workers_and_says_interrupted(tmp_path):
    store = write_store(synthetic_store(30, 40, seed=2), tmp_path / "feats.json")
    argv = ["eval", str(store), "-o", str(tmp_path / "run"), "--split-by", "stream", "--splits", "10", "--jobs", "2"]
    # Ctrl-C as in a terminal (a job a script starts in the background inherits SIGINT ignored).
    script = (
        "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        f"from handover_cli.cli import app; app({argv!r}, prog_name='handover')\n"
    )
    driver = subprocess.Popen(
        [sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while len(workers := _children(driver.pid)) < 2 and driver.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert len(workers) == 2, driver.communicate()
    time.sleep(1.0)  # the workers are fitting
    os.killpg(driver.pid, signal.SIGINT)  # the whole process group, as a terminal's Ctrl-C
    out, err = driver.communicate(timeout=30)
    assert (driver.returncode, out) == (130, ""), err
    assert err.endswith("interrupted\n")
    assert all(_gone(pid) for pid in workers)
