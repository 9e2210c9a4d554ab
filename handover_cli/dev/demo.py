"""`make demo`: the whole job, slice -> extract -> label -> train -> eval -> predict, on a generated clip.

Each step runs the real `handover` command in a subprocess and prints it first, so the demo doubles as
a transcript a new user can copy. Without pretrained weights and without network, it stops at `extract`
with one line per missing weight file (printed by `extract` itself) and says so; where the authors' released
kwan2020 feature store is at hand, it then evaluates on it, so a newcomer still sees numbers from real recordings.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from handover_cli.datasets import DEFAULT_ROOT, find_dataset
from handover_cli.errors import MissingWeightsError

CLIP_FPS = 10
CLIP_SECONDS = 6
CLIP_SIZE = (320, 240)
# Where the demo looks for kwan2020: where `handover datasets fetch` puts it, then the team's shared copy.
DATASET_ROOTS = (DEFAULT_ROOT, Path(__file__).resolve().parents[2].parent / "shared" / "datasets")


def write_clip(path: Path) -> Path:
    """A person-like figure that holds a red ball at its side, then reaches it out (second half)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    width, height = CLIP_SIZE
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), CLIP_FPS, (width, height))
    n = CLIP_FPS * CLIP_SECONDS
    for i in range(n):
        frame = np.full((height, width, 3), (200, 210, 220), np.uint8)
        reach = min(1.0, max(0.0, (i - n / 2) / (n / 6)))
        cx = 130
        cv2.circle(frame, (cx, 60), 22, (140, 170, 210), -1)
        cv2.rectangle(frame, (cx - 25, 85), (cx + 25, 170), (90, 60, 40), -1)
        hand = (int(cx + 30 + 90 * reach), int(150 - 40 * reach))
        cv2.line(frame, (cx + 20, 95), hand, (140, 170, 210), 10)
        cv2.circle(frame, hand, 14, (30, 30, 200), -1)
        writer.write(frame)
    writer.release()
    return path


def run_step(args: list[str]) -> int:
    print(f"$ handover {shlex.join(args)}", flush=True)
    return subprocess.run([sys.executable, "-m", "handover_cli", *args], check=False).returncode


def run_demo(workdir: Path, fetch: bool = True, dataset_roots: tuple[Path, ...] = DATASET_ROOTS) -> int:
    """`fetch=False` never tries the network (tests)."""
    clip = write_clip(workdir / "clip.mp4")
    frames, feats, run = workdir / "frames", workdir / "feats.json", workdir / "run"
    print(f"Generated {clip} ({CLIP_SECONDS} s at {CLIP_FPS} fps).", flush=True)
    if code := run_step(["slice", str(clip), "-o", str(frames), "--every", "2"]):
        return code
    extract = ["extract", str(frames), "-o", str(feats), "--object-classes", "any"]
    code = run_step(extract)
    if code == MissingWeightsError.exit_code and fetch and run_step(["models", "fetch"]) == 0:
        code = run_step(extract)
    if code == MissingWeightsError.exit_code:
        print(
            "demo stopped before `extract`: the pretrained weights above are missing and could not be "
            "fetched; copy them where each line says, then run `make demo` again.",
            flush=True,
        )
        return _eval_kwan2020(workdir, dataset_roots)
    if code:
        return code
    half = CLIP_FPS * CLIP_SECONDS // 2
    steps = [
        ["label", str(feats), "--ranges", f"clip:0-{half - 1}=0", "--ranges", f"clip:{half}-{2 * half}=1"],
        ["label", str(feats), "--summary"],
        ["train", str(feats), "-o", str(run), "--no-no-object-rule"],
        ["eval", str(feats), "--splits", "5", "--split-by", "frame", "-o", str(workdir / "eval"),
         "--no-no-object-rule"],
        ["predict", str(clip), "--model", str(run), "--every", "2", "-o", str(workdir / "predictions.jsonl"),
         "--annotate", str(workdir / "annotated")],
    ]  # fmt: skip
    for step in steps:
        if code := run_step(step):
            return code
    print(f"demo finished: outputs in {workdir}/ (the generated clip shows no real person, so its numbers "
          "only show that every stage runs).", flush=True)  # fmt: skip
    return 0


def _eval_kwan2020(workdir: Path, roots: tuple[Path, ...]) -> int:
    """Without weights, real numbers still: `eval` on the authors' released features, whole videos held out."""
    store = find_dataset("kwan2020", roots)
    if store is None:
        print("To see numbers from real recordings without the weights, run `handover datasets fetch kwan2020` "
              "(the authors' released features), then `make demo` again.", flush=True)  # fmt: skip
        return 0
    print(f"The authors' released features are at {store}: evaluating on them instead (whole videos held out).",
          flush=True)  # fmt: skip
    if code := run_step(["eval", str(store), "--split-by", "video", "-o", str(workdir / "kwan2020-eval")]):
        return code
    print(f"demo finished: metrics of the classifier on unseen videos of kwan2020 in {workdir}/kwan2020-eval/.",
          flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(run_demo(Path(sys.argv[1] if len(sys.argv) > 1 else "demo")))
