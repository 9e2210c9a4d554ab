"""The demo's offline paths: the real CORSMAL handover through every stage, or (without it) the generated clip that
stops at `extract` with the missing-weight lines, then evaluates on kwan2020 where that file is at hand."""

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
    assert (
        run_demo(tmp_path / "demo", fetch=False, dataset_roots=(tmp_path / "datasets",), corsmal=tmp_path / "none") == 0
    )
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

    assert (
        run_demo(workdir, fetch=False, dataset_roots=(tmp_path / "datasets", tmp_path / "shared"), corsmal=tmp_path)
        == 0
    )
    assert [args[0] for args in commands] == ["slice", "extract", "eval"]
    assert commands[-1] == ["eval", str(store), "--split-by", "video", "-o", str(workdir / "kwan2020-eval")]
    assert "demo finished: metrics of the classifier on unseen videos of kwan2020" in capsys.readouterr().out


def test_demo_on_the_real_handover_runs_every_stage_and_prints_the_start(tmp_path, monkeypatch, capsys):
    for view in ("c1", "c2"):
        (tmp_path / f"s0_fi0_fu0_b0_l0_{view}.mp4").write_bytes(b"")
    commands = []

    def fake_step(args):
        commands.append(args)
        if args[0] == "predict":
            event = {"event": "handover_start", "time": 1.9, "frame": 57, "video_name": "s0_fi0_fu0_b0_l0_c2"}
            (tmp_path / "demo").mkdir()
            (tmp_path / "demo" / "predictions.jsonl").write_text(json.dumps(event) + "\n")
        return 0

    monkeypatch.setattr(demo, "run_step", fake_step)
    assert run_demo(tmp_path / "demo", fetch=False, corsmal=tmp_path) == 0
    assert [args[0] for args in commands] == ["slice", "extract", "label"] * 2 + ["train", "predict"]
    assert commands[1][-2:] == ["--profile", "realtime"]
    assert commands[2][-3:] == ["s0_fi0_fu0_b0_l0_c1:0-55=0", "--ranges", "s0_fi0_fu0_b0_l0_c1:56-76=1"]
    assert str(tmp_path / "demo" / "feats-c1.json") == commands[6][1]
    assert capsys.readouterr().out.endswith(
        "the model starts a handover in view c2 at 1.90 s; the authors annotate its start at frame 56, 1.87 s "
        f"(outputs in {tmp_path / 'demo'}/).\n"
    )
