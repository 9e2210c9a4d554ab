"""How far two `extract` runs of the same frames differ when only the batch make-up does (as between a shard and
the whole run): the largest absolute and relative difference of any number in the records, per precision.

`handover merge` counts a frame two stores hold as one when every number agrees within its tolerance
(stages/extract/merge.py `TOLERANCE`); this is the measurement behind it. Stand-in weights (the exact architectures,
random; tests/standin_weights.py) in a temporary TORCH_HOME, low thresholds so that boxes, people and faces pass.

    PYTHONPATH=. .venv/bin/python benchmarks/batch_noise.py [--frames 6] [--precision fp32 bf16]

One line per precision: `<precision>: N numbers, max |diff| A, max relative R, records of other shape S`.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from standins import ROOT, load_standin_helper

ASTRONAUT = ROOT.parent / "shared" / "fixtures" / "astronaut.png"


def leaves(value, where: str = "") -> Iterator[tuple[str, object]]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield from leaves(item, f"{where}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from leaves(item, f"{where}[{i}]")
    else:
        yield where, value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--precision", nargs="+", default=["fp32", "bf16"])
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="batch_noise_"))
    standins = load_standin_helper().write_standin_weights(work / "torch_home")
    os.environ["TORCH_HOME"] = str(standins.torch_home)
    os.environ["HANDOVER_HOPENET_WEIGHTS"] = str(standins.hopenet)

    import torch
    from PIL import Image

    from handover_cli.stages.extract import ExtractConfig, extract

    frames = work / "frames"
    frames.mkdir()
    source = Image.open(ASTRONAUT).convert("RGB")  # a real face, so that MTCNN and Hopenet run
    for i in range(args.frames):
        source.rotate(7 * i).resize((160, 160)).save(frames / f"f{i}.png")
    print(f"{args.frames} frames 160x160, torch {torch.__version__}, cpu {torch.backends.cpu.get_cpu_capability()}")
    for precision in args.precision:
        runs = []
        for batch in (1, 4):
            config = ExtractConfig(
                device="cpu", precision=precision, batch_size=batch, workers=1, min_size=160, max_size=160,
                object_score=0.05, person_score=0.3, face_prob=0.5,
            )  # fmt: skip
            output = work / f"{precision}-{batch}.json"
            extract([frames], output, config)
            runs.append(json.loads(output.read_text())["frames"])
        numbers, worst, worst_relative, other_shape = 0, 0.0, 0.0, 0
        for one, four in zip(*runs, strict=True):
            a, b = dict(leaves(one)), dict(leaves(four))
            if a.keys() != b.keys():
                other_shape += 1
                continue
            for key, x in a.items():
                y = b[key]
                if isinstance(x, float) and isinstance(y, float):
                    numbers += 1
                    worst = max(worst, abs(x - y))
                    if x != y:
                        worst_relative = max(worst_relative, abs(x - y) / max(abs(x), abs(y)))
        print(
            f"{precision}: {numbers} numbers, max |diff| {worst:.2g}, max relative {worst_relative:.2g}, "
            f"records of other shape {other_shape}"
        )


if __name__ == "__main__":
    main()
