"""The representations' extras (`+reach`, `+hands`) against their base on the one real handover the fixtures hold:
the two CORSMAL views of recording s0_fi0_fu0_b0_l0 (77 frames each, handover start annotated at frame 56),
sliced, extracted with `--profile realtime --hands` (real MediaPipe weights, inside the wheel) and labelled from
frame 56 on; then, for each representation and method, trained on one view and run on the other, both ways.

Per run: the first predicted `handover_start` (s) against the annotated one, and the accuracy of the per-frame
decision. One handover by one person, seen from two cameras: a table of what happened, not evidence that one
representation is better than another.

    .venv/bin/python benchmarks/corsmal_extras.py [--workdir DIR] [-r relative -r relative+reach ...]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from standins import cpu_line

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from handover_cli import api  # noqa: E402
from handover_cli.dev.demo import LAST_FRAME, RECORDING, START_FRAME, run_step  # noqa: E402
from handover_cli.learning.metrics import rank_auc  # noqa: E402

CORSMAL = ROOT.parent / "shared" / "fixtures" / "corsmal"
VIEWS = ("c1", "c2")
REPRESENTATIONS = (
    "relative", "relative+reach", "relative+hands", "relative+reach+hands", "geometry", "geometry+reach+hands",
)  # fmt: skip
METHODS = ("logreg", "hgb")


def stores(workdir: Path) -> dict[str, Path]:
    """Each view sliced, extracted and labelled (reused where already there)."""
    out = {}
    for view in VIEWS:
        name = f"{RECORDING}_{view}"
        frames, feats = workdir / f"frames-{view}", workdir / f"{view}.json"
        steps = [
            ["slice", str(CORSMAL / f"{name}.mp4"), "-o", str(frames)],
            ["extract", str(frames), "-o", str(feats), "--profile", "realtime", "--hands"],
            ["label", str(feats), "--ranges", f"{name}:0-{START_FRAME - 1}=0",
             "--ranges", f"{name}:{START_FRAME}-{LAST_FRAME}=1"],
        ]  # fmt: skip
        for step in steps if not feats.is_file() else []:
            if run_step(step):
                sys.exit(f"`handover {' '.join(step)}` failed")
        out[view] = feats
    return out


def measure(train: Path, test: Path, representation: str, method: str, run: Path) -> tuple:
    """On `test`: the first handover_start's time (None: none), the accuracy of the model's decisions (its window
    and rule) and of P >= 0.5 frame by frame, the first frame with P >= 0.5 (None: none) and the ROC-AUC of P."""
    api.train(train, run, api.TrainConfig(representation=representation, method=method), progress=False)
    lines = api.predict(test, api.PredictConfig(model=run, events=True), progress=False)
    starts = [line.time for line in lines if getattr(line, "event", None) == "handover_start"]
    frames = [line for line in lines if getattr(line, "decision", None) is not None]
    truth = [int(line.frame >= START_FRAME) for line in frames]
    decided = sum(line.decision == label for line, label in zip(frames, truth, strict=True)) / len(frames)
    above = [int(line.probability >= 0.5) for line in frames]
    per_frame = sum(a == label for a, label in zip(above, truth, strict=True)) / len(frames)
    first = next((line.frame for line, a in zip(frames, above, strict=True) if a), None)
    auc = rank_auc(np.asarray(truth), np.asarray([line.probability for line in frames]))
    return (starts[0] if starts else None), decided, per_frame, first, auc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("-r", "--representation", action="append", default=None)
    args = parser.parse_args()
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="corsmal-extras-"))
    paths = stores(workdir)
    annotated = api.read_store(paths["c1"]).by_key()[f"{RECORDING}_c1/{START_FRAME}"].time_s
    print(cpu_line())
    print(f"annotated handover_start: frame {START_FRAME}, {annotated:.2f} s")
    print(
        "| representation | method | train → test | handover_start (s) | − annotated (s) | accuracy, decisions "
        "| accuracy, P ≥ 0.5 | first frame P ≥ 0.5 | ROC-AUC |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for representation in args.representation or REPRESENTATIONS:
        for method in METHODS:
            for train, test in (VIEWS, VIEWS[::-1]):
                run = workdir / f"run-{representation}-{method}-{train}"
                start, decided, per_frame, first, auc = measure(paths[train], paths[test], representation, method, run)
                late = "none" if start is None else f"{start - annotated:+.2f}"
                shown = "none" if start is None else f"{start:.2f}"
                print(
                    f"| {representation} | {method} | {train} → {test} | {shown} | {late} | {decided:.3f} "
                    f"| {per_frame:.3f} | {'none' if first is None else first} | {auc:.3f} |"
                )


if __name__ == "__main__":
    main()
