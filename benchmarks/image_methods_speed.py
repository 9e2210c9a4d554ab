"""What one training epoch of each image baseline costs here, at the default settings (from scratch: speed does
not depend on the weights' values).

    .venv/bin/python benchmarks/image_methods_speed.py [--frames 64 --resolution 128 --batch-size 16]

Frames are 640x480 JPEGs made from a synthetic store (`handover_cli.dev.synthetic`: noise with the object's box filled
in). Per method it prints: decoding/rendering the frames once (cached afterwards) plus one end-to-end epoch, one
end-to-end epoch alone, the frozen-backbone feature pass (once per image), a head-only epoch, and prediction, in
wall-clock seconds and seconds per frame. Each "epoch" is one whole fit (building the network included).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from handover_cli.console import QUIET
from handover_cli.dev.synthetic import synthetic_store
from handover_cli.learning import image_pixels
from handover_cli.learning.image_methods import IMAGE_FITS
from handover_cli.schemas import TrainConfig


def frames_store(folder: Path, n_frames: int):
    store = synthetic_store(max(2, n_frames // 16), 16)
    records = [r for r in store.frames if r.label is not None][:n_frames]
    rng = np.random.default_rng(0)
    (folder / "frames").mkdir()
    placed = []
    for record in records:
        image = rng.integers(0, 90, (record.height, record.width, 3), dtype=np.uint8)
        if record.object_detection.selected is not None:
            x1, y1, x2, y2 = (int(v) for v in record.object_detection.pred_boxes[record.object_detection.selected])
            image[max(0, y1) : y2, max(0, x1) : x2] = (200, 40, 40)
        file = f"frames/{record.video_name}_{record.frame}.jpg"
        Image.fromarray(image).save(folder / file, quality=90)
        placed.append(record.model_copy(update={"file": file}))
    return placed


def timed(function) -> tuple[float, object]:
    start = time.perf_counter()
    result = function()
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--batch-size", type=int, default=16)
    args = parser.parse_args()
    print(f"torch threads {torch.get_num_threads()}, {args.frames} frames, resolution {args.resolution}")
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        records = frames_store(folder, args.frames)
        n = len(records)
        for method in IMAGE_FITS:
            image_pixels.clear_caches()
            base = {"resolution": args.resolution, "batch_size": args.batch_size, "pretrained": False, "epochs": 1}
            full = TrainConfig(method=method, representation="image", extra=base)
            frozen = TrainConfig(method=method, representation="image", extra={**base, "freeze_backbone": True})
            first, _ = timed(lambda c=full, m=method: IMAGE_FITS[m](records, c, folder, QUIET))
            epoch, predictor = timed(lambda c=full, m=method: IMAGE_FITS[m](records, c, folder, QUIET))
            predict, _ = timed(lambda p=predictor: p.predict_proba(records))
            features, _ = timed(lambda c=frozen, m=method: IMAGE_FITS[m](records, c, folder, QUIET))
            head, _ = timed(lambda c=frozen, m=method: IMAGE_FITS[m](records, c, folder, QUIET))
            print(
                f"{method:18s} decode+epoch {first:6.1f}s | epoch {epoch:6.1f}s ({epoch / n:.3f} s/frame) | "
                f"frozen features {features - head:6.1f}s ({(features - head) / n:.3f} s/frame), "
                f"head epoch {head:5.2f}s | predict {predict / n:.3f} s/frame"
            )


if __name__ == "__main__":
    main()
