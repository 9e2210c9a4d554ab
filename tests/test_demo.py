"""The demo's offline path: it slices its generated clip, stops at `extract` with the missing-weight lines, then
evaluates on kwan2020 where that file is at hand."""

from __future__ import annotations

import json

import cv2

from handover_cli.dev import demo
from handover_cli.dev.demo import CLIP_FPS, CLIP_SECONDS, run_demo, write_clip
from handover_cli.errors import MissingWeightsError


def test_generated_clip_has_the_promised_frames(tmp_path):
    clip = write_clip(tmp_path / "clip.mp4")
    video = cv2.VideoCapture(str(clip))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == CLIP_FPS * CLIP_SECONDS
    assert video.get(cv2.CAP_PROP_FPS) == CLIP_FPS


def test_demo_without_weights_stops_at_extract_and_says_why(tmp_path, capfd):
    assert run_demo(tmp_path / "demo", fetch=False, dataset_roots=(tmp_path / "datasets",)) == 0
    out, err = capfd.readouterr()
    manifest = json.loads((tmp_path / "demo" / "frames" / "frames.json").read_text())
    assert len(manifest["videos"][0]["frames"]) == CLIP_FPS * CLIP_SECONDS // 2
    assert "(keypointrcnn_resnet50_fpn) is missing: copy it to" in err
    assert "demo stopped before `extract`" in out
    assert "run `handover datasets fetch kwan2020`" in out
    assert not (tmp_path / "demo" / "feats.json").exists()


def test_demo_without_weights_goes_on_to_eval_kwan2020_when_it_is_present(tmp_path, monkeypatch, pin_kwan2020, capsys):
    payload = b"[]"
    pin_kwan2020(payload)
    store = tmp_path / "shared" / "kwan2020" / "post_processing.json"
    store.parent.mkdir(parents=True)
    store.write_bytes(payload)
    commands = []

    def fake_step(args):
        commands.append(args)
        return MissingWeightsError.exit_code if args[0] == "extract" else 0

    monkeypatch.setattr(demo, "run_step", fake_step)
    workdir = tmp_path / "demo"

    assert run_demo(workdir, fetch=False, dataset_roots=(tmp_path / "datasets", tmp_path / "shared")) == 0
    assert [args[0] for args in commands] == ["slice", "extract", "eval"]
    assert commands[-1] == ["eval", str(store), "--split-by", "video", "-o", str(workdir / "kwan2020-eval")]
    assert "demo finished: metrics of the classifier on unseen videos of kwan2020" in capsys.readouterr().out
