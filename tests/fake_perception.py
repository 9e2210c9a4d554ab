"""Fake perception modules whose detections follow from the image (so each frame's expected record is known),
flat ones that answer every image alike, and small frames folders: shared by the extract, Ray, shard, frames,
label and store tests."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from handover_cli.schemas import (
    HeadPose,
    KeypointDetection,
    ModelInfo,
    ObjectDetection,
    load_feature_store,
)
from handover_cli.stages.extract import ExtractConfig, extract


def _shade(image: np.ndarray) -> float:
    """The red value of the top-left pixel: how the fakes tell frames apart."""
    return float(image[0, 0, 0])


def fake_objects(image: np.ndarray) -> ObjectDetection:
    v = _shade(image)
    return ObjectDetection(
        pred_boxes=[[0.0, 0.0, 4.0, 4.0], [1.0, 1.0, 6.0 + v, 6.0], [2.0, 2.0, 3.0, 3.0]],
        scores=[0.99, 0.9, 0.95],
        labels=["apple", "apple", "apple"],
    )


def _person(x: float, y: float, size: float) -> list[list[float]]:
    """17 keypoints with the head (0-4) near (x, y)."""
    return [[x + i % 3, y + i % 2, 0.9] for i in range(5)] + [[x, y + size * (i + 1) / 12, 0.8] for i in range(12)]


def fake_people(image: np.ndarray) -> KeypointDetection:
    if _shade(image) == 0:  # a black frame has nobody in it
        return KeypointDetection()
    return KeypointDetection(
        pred_boxes=[[0.0, 0.0, 10.0, 10.0], [20.0, 0.0, 60.0, 50.0]],
        scores=[0.95, 0.9],
        pred_keypoints=[_person(5.0, 2.0, 8.0), _person(40.0, 5.0, 45.0)],
    )


def fake_faces(image: np.ndarray) -> list[HeadPose]:
    v = _shade(image)
    big_but_elsewhere = HeadPose(yaw=1.0, pitch=2.0, roll=3.0, box=[100.0, 100.0, 140.0, 140.0], score=0.99)
    on_the_person = HeadPose(yaw=v, pitch=-v, roll=0.5, box=[38.0, 3.0, 44.0, 9.0], score=0.97)
    return [big_but_elsewhere, on_the_person]


class FakeModule:
    def __init__(self, role: str, detect, missing: tuple[str, ...] = (), stop_after: int | None = None, how="raise"):
        self.role, self.detect, self.missing = role, detect, list(missing)
        self.stop_after, self.how = stop_after, how
        self.calls: list[int] = []
        self.loaded = None

    def models(self) -> list[ModelInfo]:
        return [ModelInfo(role=self.role, name=f"fake-{self.role}", weights="none")]

    def missing_weights(self) -> list[str]:
        return list(self.missing)

    def load(self, device: torch.device, precision: str) -> None:
        self.loaded = (device, precision)

    def __call__(self, images: list[np.ndarray]) -> list:
        if self.stop_after is not None and sum(self.calls) >= self.stop_after:
            if self.how == "kill":
                os._exit(137)
            raise KeyboardInterrupt
        self.calls.append(len(images))
        return [self.detect(image) for image in images]


def fake_modules(**object_options) -> dict[str, FakeModule]:
    return {
        "object": FakeModule("object", fake_objects, **object_options),
        "keypoints": FakeModule("keypoints", fake_people),
        "headpose": FakeModule("headpose", fake_faces),
    }


CONFIG = ExtractConfig(device="cpu", precision="fp32", batch_size=2, workers=2)


def make_frames(root: Path, shades=(10, 20, 30, 40, 50), size=(80, 60)) -> Path:
    folder = root / "frames" / "clip"
    folder.mkdir(parents=True, exist_ok=True)
    for i, shade in enumerate(shades):
        Image.new("RGB", size, (shade, 0, 0)).save(folder / f"clip_{i:06d}.png")
    return root / "frames"


def frames_of(path: Path) -> list[dict]:
    return [record.model_dump() for record in load_feature_store(path).frames]


def run_until_killed(frames_dir: str, output: str, stop_after: int) -> None:
    """Entry point of the kill -9 subprocess: dies inside the model call after `stop_after` frames."""
    extract([Path(frames_dir)], Path(output), CONFIG, modules=fake_modules(stop_after=stop_after, how="kill"))


# --- flat fakes: every image answered alike, for the tests of frame keys, resume files and failing models -------------


SERIAL = ExtractConfig(device="cpu", precision="fp32", batch_size=4, workers=0)


def write_png(path: Path, size=(80, 60), shade: int = 40) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, (shade, 0, 0)).save(path)
    return path


class FlatModule:
    """A perception module answering every image alike; `fail_below` makes it raise on small images."""

    def __init__(self, role: str, answer, fail_below: int = 0):
        self.role, self.answer, self.fail_below = role, answer, fail_below
        self.batches: list[int] = []

    def models(self) -> list[ModelInfo]:
        return [ModelInfo(role=self.role, name=f"fake-{self.role}", weights="none")]

    def missing_weights(self) -> list[str]:
        return []

    def load(self, device, precision) -> None:
        pass

    def __call__(self, images: list[np.ndarray]) -> list:
        self.batches.append(len(images))
        if any(min(image.shape[:2]) < self.fail_below for image in images):
            raise ValueError("torch.cat(): expected a non-empty list of Tensors")
        return [self.answer() for _ in images]


def flat_modules(**headpose) -> dict:
    person = KeypointDetection(pred_boxes=[[0.0, 0.0, 9.0, 9.0]], scores=[0.9], pred_keypoints=[[[1.0, 1.0, 1.0]] * 17])
    return {
        "object": FlatModule("object", ObjectDetection),
        "keypoints": FlatModule("keypoints", lambda: person),
        "headpose": FlatModule(
            "headpose", lambda: [HeadPose(yaw=1.0, pitch=2.0, roll=3.0, box=[1.0, 1.0, 5.0, 5.0])], **headpose
        ),
    }
