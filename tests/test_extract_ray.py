"""`extract --ray`: the store of a Ray run is a local run's, through worker deaths and a killed driver.

One local Ray (2 CPUs) serves every test of the module: starting one costs seconds.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fake_perception import CONFIG, FakeModule, fake_modules, fake_objects, frames_of, make_frames
from helpers import assert_same_records
from PIL import Image

from handover_cli.errors import OutputError
from handover_cli.schemas import load_feature_store
from handover_cli.stages.extract import extract
from handover_cli.stages.extract_config import ExtractConfig
from handover_cli.stages.extract_ray import RayOptions, extract_on_ray
from handover_cli.stages.extract_resume import sidecar_path

ROOT = Path(__file__).resolve().parents[1]
SHADES = (10, 20, 30, 40, 50, 60, 70, 80)


@pytest.fixture(scope="module")
def ray_address():
    ray = pytest.importorskip("ray")
    with pytest.MonkeyPatch.context() as patch:
        # The workers import these tests' fakes (pickled by reference), so they need the tests on their path.
        patch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")]))
        ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


class DiesOnce(FakeModule):
    """The object module, whose worker process exits in its first call of the whole test (a marker file)."""

    def __init__(self, marker: str):
        super().__init__("object", fake_objects)
        self.marker = marker

    def __call__(self, images):
        if not os.path.exists(self.marker):
            Path(self.marker).touch()
            os._exit(1)
        return super().__call__(images)


class Slow(FakeModule):
    def __call__(self, images):
        time.sleep(0.3)
        return super().__call__(images)


def dying_modules(marker: str):
    return lambda config: {**fake_modules(), "object": DiesOnce(marker)}


def slow_modules(config):
    return {**fake_modules(), "object": Slow("object", fake_objects)}


def fakes(config):
    return fake_modules()


def drive(frames_dir: str, output: str, address: str) -> None:
    """Entry point of the driver the test kills: a slow Ray run connected to the test's Ray."""
    options = RayOptions(address=address, workers=2, block_size=1, modules=slow_modules)
    extract_on_ray([Path(frames_dir)], Path(output), CONFIG, options)


def test_ray_store_equals_the_local_store_on_standin_weights(tmp_path, standin_torch_home, ray_address, astronaut_path):
    """Textured frames (crops of the astronaut), so that the stand-ins' detections are not near-ties; compared as
    sets within float32's tolerance, since a Ray worker's threads need not sum in the local run's order."""
    frames_dir = tmp_path / "frames" / "clip"
    frames_dir.mkdir(parents=True)
    astronaut = Image.open(astronaut_path).convert("RGB")
    for i, left in enumerate((0, 160)):
        astronaut.crop((left, 0, left + 320, 240)).resize((96, 72)).save(frames_dir / f"clip_{i:06d}.png")
    (frames_dir / "clip_000009.png").write_bytes(b"not an image")
    config = ExtractConfig(
        device="cpu", precision="fp32", batch_size=2, workers=1, min_size=64, max_size=96, object_classes=["any"],
        object_score=0.6, person_score=0.6, face_prob=0.5,
    )  # fmt: skip
    local = extract([frames_dir.parent], tmp_path / "local.json", config)
    on_ray = extract_on_ray([frames_dir.parent], tmp_path / "ray.json", config, RayOptions(workers=1, block_size=2))
    records = load_feature_store(tmp_path / "ray.json").frames
    assert_same_records(
        records, load_feature_store(tmp_path / "local.json").frames, object_score=0.05, person_score=0.6
    )
    # Random weights, low thresholds: something to compare (about 15 objects, 2-4 people and a face per frame).
    assert all(r.object_detection.pred_boxes and r.keypoint_detection.pred_boxes for r in records[:2])
    assert records[-1].status.startswith("error: ")
    fields = ("frames", "ok", "failed", "no_person", "no_object", "no_face", "device", "precision")
    assert [getattr(on_ray, f) for f in fields] == [getattr(local, f) for f in fields]
    assert not sidecar_path(tmp_path / "ray.json").exists()


def test_a_worker_that_dies_has_its_frames_redone(tmp_path, ray_address):
    frames_dir = make_frames(tmp_path, shades=SHADES)
    marker = tmp_path / "died"
    options = RayOptions(workers=2, block_size=2, modules=dying_modules(str(marker)))
    summary = extract_on_ray([frames_dir], tmp_path / "ray.json", CONFIG, options)
    assert marker.exists()
    extract([frames_dir], tmp_path / "local.json", CONFIG, modules=fake_modules())
    assert frames_of(tmp_path / "ray.json") == frames_of(tmp_path / "local.json")
    assert (summary.frames, summary.resumed) == (len(SHADES), 0)


def test_a_worker_that_dies_too_often_is_one_line_and_resumable(tmp_path, ray_address):
    frames_dir = make_frames(tmp_path, shades=SHADES[:4])
    marker = tmp_path / "died"
    options = RayOptions(workers=1, block_size=4, max_restarts=0, modules=dying_modules(str(marker)))
    with pytest.raises(OutputError) as err:
        extract_on_ray([frames_dir], tmp_path / "ray.json", CONFIG, options)
    assert str(err.value) == (
        "ray: a worker died on the block from frame clip/0 (restarts allowed: 0); "
        "the finished frames are kept: run the same command to resume"
    )
    assert sidecar_path(tmp_path / "ray.json").exists()


def test_a_killed_driver_resumes_on_ray_to_the_same_store(tmp_path, ray_address):
    frames_dir = make_frames(tmp_path, shades=SHADES)
    output = tmp_path / "ray.json"
    script = (
        f"import sys; sys.path[:0] = [{str(ROOT / 'tests')!r}]\n"
        "import test_extract_ray\n"
        f"test_extract_ray.drive({str(frames_dir)!r}, {str(output)!r}, {ray_address!r})\n"
    )
    driver = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stderr=subprocess.PIPE)
    sidecar = sidecar_path(output)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and driver.poll() is None:
        if sidecar.exists() and len(sidecar.read_text().splitlines()) >= 3:  # header + two finished blocks
            break
        time.sleep(0.05)
    driver.send_signal(signal.SIGKILL)
    assert driver.wait() == -signal.SIGKILL, driver.stderr.read().decode()
    assert not output.exists()
    summary = extract_on_ray([frames_dir], output, CONFIG, RayOptions(workers=2, modules=fakes))
    assert 2 <= summary.resumed < len(SHADES)
    extract([frames_dir], tmp_path / "local.json", CONFIG, modules=fake_modules())
    assert frames_of(output) == frames_of(tmp_path / "local.json")


def test_without_ray_the_option_says_how_to_install_it(tmp_path, cli, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    frames_dir = make_frames(tmp_path, shades=(10,))
    result = cli("extract", frames_dir, "-o", tmp_path / "f.json", "--ray", "local")
    assert result.exit_code == 1
    assert result.stderr == (
        "error: --ray needs Ray, which is not installed: pip install 'handover-cli[ray]' (or pip install ray==2.60.0)\n"
    )
