"""`make demo`: the whole job, slice -> extract -> label -> train -> predict, on a real handover with real weights.

Each step runs the real `handover` command in a subprocess and prints it first, so the demo doubles as a transcript
a new user can copy. It takes the two views of the CORSMAL handover in `../shared/fixtures/corsmal/` (its README:
the authors annotate the handover start at frame 56): both sliced, extracted with `--profile realtime` (MediaPipe,
whose models are inside its wheel, so nothing is downloaded), labelled from frame 56 on, a model trained on one
view and run on the other; it prints the predicted `handover_start` against the annotated one. Where the authors'
released kwan2020 feature store is at hand and the clips are not, it evaluates on it, whole videos held out (about
3 minutes on 2 cores: it would not fit beside the real clip). Without the clips it runs on a generated one, where
`extract` stops for want of the accurate profile's weights and says so.
"""

from __future__ import annotations

import json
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
SHARED = Path(__file__).resolve().parents[2].parent / "shared"
# Where the demo looks for kwan2020: where `handover datasets fetch` puts it, then the team's shared copy.
DATASET_ROOTS = (DEFAULT_ROOT, SHARED / "datasets")
CORSMAL = SHARED / "fixtures" / "corsmal"
# The recording and its annotated handover start (corsmal/handover_start.csv); 77 frames at 30 fps per view.
RECORDING, START_FRAME, LAST_FRAME, VIDEO_FPS = "s0_fi0_fu0_b0_l0", 56, 76, 30.0
TRAIN_VIEW, TEST_VIEW = "c1", "c2"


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


def run_demo(
    workdir: Path, fetch: bool = True, dataset_roots: tuple[Path, ...] = DATASET_ROOTS, corsmal: Path = CORSMAL
) -> int:
    """`fetch=False` never tries the network (tests)."""
    if (corsmal / f"{RECORDING}_{TRAIN_VIEW}.mp4").is_file():
        return _real_handover(workdir, corsmal)
    return _generated_clip(workdir, fetch, dataset_roots)


def _real_handover(workdir: Path, corsmal: Path) -> int:
    """Both views sliced and extracted, labelled from the annotated start, trained on one, predicted on the other."""
    stores = {}
    for view in (TRAIN_VIEW, TEST_VIEW):
        name = f"{RECORDING}_{view}"
        frames, stores[view] = workdir / f"frames-{view}", workdir / f"feats-{view}.json"
        steps = [
            ["slice", str(corsmal / f"{name}.mp4"), "-o", str(frames)],
            ["extract", str(frames), "-o", str(stores[view]), "--profile", "realtime"],
            ["label", str(stores[view]), "--ranges", f"{name}:0-{START_FRAME - 1}=0",
             "--ranges", f"{name}:{START_FRAME}-{LAST_FRAME}=1"],
        ]  # fmt: skip
        for step in steps:
            if code := run_step(step):
                return code
    predictions = workdir / "predictions.jsonl"
    steps = [
        ["train", str(stores[TRAIN_VIEW]), "-o", str(workdir / "run"), "--method", "logreg"],
        ["predict", str(stores[TEST_VIEW]), "--model", str(workdir / "run"), "-o", str(predictions), "--events"],
    ]
    for step in steps:
        if code := run_step(step):
            return code
    lines = [json.loads(line) for line in predictions.read_text().splitlines() if line.strip()]
    starts = [f"{line['time']:.2f}" for line in lines if line.get("event") == "handover_start"]
    found = (
        f"starts a handover in view {TEST_VIEW} at {', '.join(starts)} s"
        if starts
        else f"starts no handover in view {TEST_VIEW} (one view of one person is too little to learn from)"
    )
    print(f"demo finished: trained on view {TRAIN_VIEW} (one video), the model {found}; "
          f"the authors annotate its start at frame {START_FRAME}, {START_FRAME / VIDEO_FPS:.2f} s "
          f"(outputs in {workdir}/).", flush=True)  # fmt: skip
    return 0


def _generated_clip(workdir: Path, fetch: bool, dataset_roots: tuple[Path, ...]) -> int:
    """Without the real clips: the generated one, through the accurate profile as far as its weights allow."""
    clip = write_clip(workdir / "clip.mp4")
    frames, feats, run = workdir / "frames", workdir / "feats.json", workdir / "run"
    print(f"{CORSMAL} is not here: generated {clip} ({CLIP_SECONDS} s at {CLIP_FPS} fps) instead.", flush=True)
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
        ["train", str(feats), "-o", str(run), "--no-no-object-rule"],
        ["predict", str(clip), "--model", str(run), "--every", "2", "-o", str(workdir / "predictions.jsonl")],
    ]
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
