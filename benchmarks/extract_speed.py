"""Speed of `handover extract` against a naive loop, in one process, on the same synthetic frames.

(a) naive: one frame at a time, fp32, the three models called one after another, built with torchvision's
    default construction (box_score_thresh=0.05) and filtered to the paper's thresholds afterwards;
(b) `extract` with its best settings for this machine (precision `auto`, batches, decoding threads).
Then, on the first --check-frames frames, the fp32 optimised path is compared with the naive loop (it must
select the same detections) and, where `auto` chose bf16, bf16 with fp32 (keypoints in px, angles in degrees).

Stand-in weights (the exact architectures, the real file names) come from the one calibrated helper
(tests/standin_weights.py): speed does not depend on the weights' values except through how many detections pass
the thresholds (the keypoint head runs once per kept person), so the classification heads are set on the clip's
first and last frames to pass about 2 people and 2 apples at 0.85 (and about 8 people at torchvision's 0.05, which
the naive loop's keypoint head runs on); the counts actually seen are printed. MTCNN has its real weights and
finds the astronaut's face pasted into every frame. The CPU line says what torch used (AVX2, AVX-512, AMX).

    .venv/bin/python benchmarks/extract_speed.py [--frames 2] [--check-frames 1]

The last line is `speedup X.XX` (naive seconds per frame / extract seconds per frame, one run).
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import handover_cli  # noqa: F401 - first: it makes torch's OpenMP threads wait passively (set before torch loads)

# isort: split
import numpy as np
import torch
from PIL import Image
from standins import cpu_line, load_standin_helper

APPLE = "apple"
THRESHOLD = 0.85
FACE_PROB = 0.95


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def make_frames(folder: Path, count: int, helper) -> list[Path]:
    """A 640x480 clip: one scene, the astronaut (a real face) moving 4 px a frame; the first is the warm-up."""
    paths = []
    for i in range(count):
        path = folder / ("warmup" if i == 0 else "bench") / f"bench_{i:06d}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(helper.scene(shift=4 * i)).save(path)
        paths.append(path)
    return paths


class Timed:
    """A perception module whose calls are timed, for the per-model breakdown."""

    def __init__(self, module):
        self.module, self.role, self.seconds = module, module.role, 0.0

    def __getattr__(self, name):
        return getattr(self.module, name)

    def __call__(self, images):
        started = time.perf_counter()
        result = self.module(images)
        self.seconds += time.perf_counter() - started
        return result


# --- (a) the naive loop --------------------------------------------------------------------------


class Naive:
    """What a first script would do: default construction, one frame at a time, filter afterwards."""

    def __init__(self):
        from facenet_pytorch import MTCNN

        from handover_cli.perception import weights
        from handover_cli.perception.headpose import Hopenet

        self.detector = self._torchvision(weights.SPECS["fasterrcnn_resnet50_fpn_v2"])
        self.keypoints = self._torchvision(weights.SPECS["keypointrcnn_resnet50_fpn"])
        self.mtcnn = MTCNN(keep_all=True)
        self.hopenet = Hopenet().eval()
        self.hopenet.load_state_dict(torch.load(weights.HOPENET.path(), weights_only=True))
        self.above_default: list[int] = []
        self.seconds = {"object": 0.0, "keypoints": 0.0, "headpose": 0.0}

    def _timed(self, role: str, func, *args):
        started = time.perf_counter()
        result = func(*args)
        self.seconds[role] += time.perf_counter() - started
        return result

    @staticmethod
    def _torchvision(spec) -> torch.nn.Module:
        model = spec.build()
        model.load_state_dict(torch.load(spec.path(), weights_only=True))
        return model.eval()

    def __call__(self, path: Path):
        from handover_cli.perception.headpose import bins_to_degrees, face_tensor
        from handover_cli.schemas import HeadPose, KeypointDetection, ObjectDetection
        from handover_cli.vocab import COCO_CATEGORIES

        image = np.array(Image.open(path).convert("RGB"))
        tensor = torch.from_numpy(image).permute(2, 0, 1).float() / 255
        with torch.inference_mode():
            found = self._timed("object", self.detector, [tensor])[0]
            keep = [
                i
                for i, (s, c) in enumerate(zip(found["scores"].tolist(), found["labels"].tolist(), strict=True))
                if s >= THRESHOLD and COCO_CATEGORIES[c] == APPLE
            ]
            objects = ObjectDetection(
                pred_boxes=[found["boxes"][i].tolist() for i in keep],
                scores=[float(found["scores"][i]) for i in keep],
                labels=[APPLE] * len(keep),
            )
            people = self._timed("keypoints", self.keypoints, [tensor])[0]
            self.above_default.append(len(people["scores"]))
            keep = [i for i, s in enumerate(people["scores"].tolist()) if s >= THRESHOLD]
            persons = KeypointDetection(
                pred_boxes=[people["boxes"][i].tolist() for i in keep],
                scores=[float(people["scores"][i]) for i in keep],
                pred_keypoints=[
                    [
                        [x, y, s]
                        for (x, y, _), s in zip(
                            people["keypoints"][i].tolist(), people["keypoints_scores"][i].tolist(), strict=True
                        )
                    ]
                    for i in keep
                ],
            )
            started = time.perf_counter()
            boxes, probs = self.mtcnn.detect(Image.fromarray(image))
            faces = []
            for box, prob in zip(boxes if boxes is not None else [], probs if probs is not None else [], strict=True):
                if prob >= FACE_PROB:
                    yaw, pitch, roll = (
                        float(bins_to_degrees(t)[0]) for t in self.hopenet(face_tensor(image, box)[None])
                    )
                    faces.append(
                        HeadPose(yaw=yaw, pitch=pitch, roll=roll, box=[float(v) for v in box], score=float(prob))
                    )
            self.seconds["headpose"] += time.perf_counter() - started
        return objects, persons, faces


# --- comparisons ---------------------------------------------------------------------------------


def _max_diff(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return 0.0 if a.size == 0 and b.size == 0 else float(np.abs(a - b).max())


def same_detections(naive, record, tol: float = 1e-2) -> tuple[bool, float]:
    """Same kept boxes, keypoints and faces (within `tol` px / degrees); the largest difference."""
    objects, persons, faces = naive
    got_o, got_p, got_f = record.object_detection, record.keypoint_detection, record.head_pose_estimation.predictions
    if (len(objects.pred_boxes), len(persons.pred_boxes), len(faces)) != (
        len(got_o.pred_boxes),
        len(got_p.pred_boxes),
        len(got_f),
    ):
        return False, math.inf
    diff = max(
        _max_diff(objects.pred_boxes, got_o.pred_boxes),
        _max_diff(persons.pred_boxes, got_p.pred_boxes),
        _max_diff(
            [[k[:2] for k in p] for p in persons.pred_keypoints], [[k[:2] for k in p] for p in got_p.pred_keypoints]
        ),
        _max_diff([f.box for f in faces], [f.box for f in got_f]),
        _max_diff([[f.yaw, f.pitch, f.roll] for f in faces], [[f.yaw, f.pitch, f.roll] for f in got_f]),
    )
    return diff <= tol, diff


def iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy
    return ix * iy / union if union > 0 else 0.0


def bf16_changes(fp32_records, bf16_records) -> dict[str, float | int]:
    """Per frame: how far the selected person's keypoints, box and face angles move when the same person
    (selected boxes overlapping by IoU >= 0.5) is selected; how often another one (or none) is selected."""
    change = {"keypoint_px": 0.0, "box_px": 0.0, "angle_deg": 0.0, "score": 0.0, "other_person": 0, "counts": 0}
    for a, b in zip(fp32_records, bf16_records, strict=True):
        pa, pb = a.keypoint_detection, b.keypoint_detection
        change["counts"] += (len(a.object_detection.pred_boxes) != len(b.object_detection.pred_boxes)) + (
            len(pa.pred_boxes) != len(pb.pred_boxes)
        )
        if pa.selected is None or pb.selected is None:
            change["other_person"] += (pa.selected is None) != (pb.selected is None)
        elif iou(pa.pred_boxes[pa.selected], pb.pred_boxes[pb.selected]) < 0.5:
            change["other_person"] += 1
        else:
            ka, kb = pa.pred_keypoints[pa.selected], pb.pred_keypoints[pb.selected]
            change["keypoint_px"] = max(change["keypoint_px"], _max_diff([k[:2] for k in ka], [k[:2] for k in kb]))
            change["box_px"] = max(change["box_px"], _max_diff(pa.pred_boxes[pa.selected], pb.pred_boxes[pb.selected]))
            change["score"] = max(change["score"], abs(pa.scores[pa.selected] - pb.scores[pb.selected]))
        fa, fb = a.head_pose_estimation, b.head_pose_estimation
        if fa.selected is not None and fb.selected is not None:
            x, y = fa.predictions[fa.selected], fb.predictions[fb.selected]
            change["angle_deg"] = max(
                change["angle_deg"], _max_diff([x.yaw, x.pitch, x.roll], [y.yaw, y.pitch, y.roll])
            )
    return change


# --- main ----------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2)
    parser.add_argument("--check-frames", type=int, default=1, help="frames for the fp32/bf16 comparisons")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()

    began = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="extract_speed_"))
    try:
        run(args, work, began)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def run(args: argparse.Namespace, work: Path, began: float) -> None:
    from handover_cli.devices import resolve_precision
    from handover_cli.schemas import FrameRecord, load_feature_store
    from handover_cli.stages.extract import ExtractConfig, default_modules, extract, iter_extract

    helper = load_standin_helper()
    torch.manual_seed(0)
    paths = make_frames(work / "frames", args.frames + 1, helper)
    warmup, paths = paths[0], paths[1:]
    print(f"{cpu_line()}; {len(paths)} frames of 640x480", flush=True)
    started = time.perf_counter()
    clip = [np.array(Image.open(path).convert("RGB")) for path in (paths[0], paths[-1])]
    standins = helper.calibrated_standins(work / "torch_home", clip)
    os.environ["TORCH_HOME"] = str(standins.torch_home)
    os.environ["HANDOVER_HOPENET_WEIGHTS"] = str(standins.hopenet)
    print(f"stand-in weights written and calibrated in {time.perf_counter() - started:.1f} s", flush=True)

    naive = Naive()
    naive(warmup)
    naive.above_default.clear()
    naive.seconds = dict.fromkeys(naive.seconds, 0.0)
    started = time.perf_counter()
    naive_results = [naive(path) for path in paths]
    naive_s = (time.perf_counter() - started) / len(paths)
    naive_rss = peak_rss_mb()
    people = [len(p.pred_boxes) for _, p, _ in naive_results]
    apples = [len(o.pred_boxes) for o, _, _ in naive_results]
    faces = [len(f) for _, _, f in naive_results]
    print(f"(a) naive:   {1 / naive_s:.3f} frames/s ({naive_s:.2f} s/frame); peak RSS {naive_rss:.0f} MB", flush=True)
    print(
        f"    detections per frame: people >= 0.85 {people}, people >= 0.05 (keypoint head runs on these) "
        f"{naive.above_default}, apples >= 0.85 {apples}, faces {faces}",
        flush=True,
    )
    print("    s/frame by model: " + ", ".join(f"{r} {t / len(paths):.2f}" for r, t in naive.seconds.items()))
    del naive

    best = ExtractConfig(device="cpu", precision="auto", batch_size=args.batch_size, workers=args.workers)
    precision = resolve_precision("auto", torch.device("cpu"))
    extract([warmup], work / "warmup.json", best)
    modules = {role: Timed(module) for role, module in default_modules(best).items()}
    summary = extract([work / "frames" / "bench"], work / "feats.json", best, modules=modules)
    best_s = 1 / summary.frames_per_s
    print(
        f"(b) extract: {summary.frames_per_s:.3f} frames/s ({best_s:.2f} s/frame) at {precision}, "
        f"batch {args.batch_size}, {args.workers} decode worker(s); peak RSS so far {peak_rss_mb():.0f} MB",
        flush=True,
    )
    print("    s/frame by model: " + ", ".join(f"{r} {m.seconds / len(paths):.2f}" for r, m in modules.items()))
    best_records = load_feature_store(work / "feats.json").frames

    check = paths[: args.check_frames]
    if precision == "fp32":  # (b) ran in fp32 already
        fp32_records: list[FrameRecord] = best_records[: len(check)]
    else:
        fp32 = ExtractConfig(device="cpu", precision="fp32", batch_size=args.batch_size, workers=args.workers)
        fp32_records = [r for r, _ in iter_extract(check, fp32, base_dir=work)]
    verdicts = [same_detections(n, r) for n, r in zip(naive_results, fp32_records, strict=False)]
    same = all(ok for ok, _ in verdicts)
    print(
        f"fp32 optimised vs naive on {len(check)} frames: same detections: {'yes' if same else 'NO'} "
        f"(largest difference {max(d for _, d in verdicts):.2e} px/deg)",
        flush=True,
    )
    if precision != "fp32":
        c = bf16_changes(fp32_records, best_records[: len(check)])
        print(
            f"{precision} vs fp32 on {len(check)} frames (stand-in weights): same selected person: keypoints move "
            f"up to {c['keypoint_px']:.2f} px, its box {c['box_px']:.2f} px, its score {c['score']:.4f}; "
            f"another or no person selected in {c['other_person']} frames; detection counts changed "
            f"{c['counts']} times; selected face's angles move up to {c['angle_deg']:.2f} deg",
            flush=True,
        )
    print(f"peak RSS {peak_rss_mb():.0f} MB; whole benchmark {time.perf_counter() - began:.0f} s")
    print(f"speedup {naive_s / best_s:.2f}")


if __name__ == "__main__":
    sys.exit(main())
