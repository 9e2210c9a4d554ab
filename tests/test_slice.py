"""`handover slice` and the video reader, on tiny videos written in tmp_path with cv2.VideoWriter."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import level, write_video

from handover_cli.errors import InputError
from handover_cli.io import video as video_module
from handover_cli.io.store import sha256_file
from handover_cli.io.video import TruncatedVideoError, VideoInfo, iter_video_frames, probe_video, select_indices
from handover_cli.schemas import FramesManifest
from handover_cli.stages import slice as slice_module
from handover_cli.stages.slice import slice_videos


@pytest.fixture(scope="session")
def videos(tmp_path_factory) -> dict[str, Path]:
    """Written once; tests copy what they modify."""
    root = tmp_path_factory.mktemp("videos")
    made = {
        "avi": write_video(root / "clip.avi", "MJPG"),
        "mp4": write_video(root / "walk.mp4", "mp4v"),
        "zero": write_video(root / "empty.avi", "MJPG", n=0),
    }
    data = made["avi"].read_bytes()
    made["truncated"] = root / "cut.avi"
    made["truncated"].write_bytes(data[: len(data) * 7 // 10])  # 15 of the 30 frames survive
    frames_start, index_start = data.find(b"movi") + 4, data.find(b"idx1")
    made["undecodable"] = root / "blank.avi"  # header and index intact, every frame's data zeroed
    made["undecodable"].write_bytes(data[:frames_start] + bytes(index_start - frames_start) + data[index_start:])
    made["garbage"] = root / "noise.mp4"
    made["garbage"].write_bytes(np.random.default_rng(0).integers(0, 256, 3000, np.uint8).tobytes())
    made["text"] = root / "notes.txt"
    made["text"].write_text("not a video\n")
    return made


def copy(src: Path, folder: Path, name: str | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return Path(shutil.copy(src, folder / (name or src.name)))


def manifest_of(out: Path) -> FramesManifest:
    return FramesManifest.model_validate_json((out / "frames.json").read_text())


def indices_of(out: Path, name: str) -> list[int]:
    (entry,) = [v for v in manifest_of(out).videos if v.name == name]
    return [frame.index for frame in entry.frames]


def mtimes(folder: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in sorted(folder.iterdir())}


# --- the happy path -----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["avi", "mp4"])
def test_slice_writes_every_frame_with_a_complete_manifest(cli, videos, tmp_path, kind):
    src = videos[kind]
    out = tmp_path / "frames"
    result = cli("slice", src, "-o", out)
    assert result.exit_code == 0, result.stderr
    assert result.stdout == f"{out / 'frames.json'}\n"
    assert f"{src.stem}: 30 frames (30 written, 0 already there)" in result.stderr

    manifest = manifest_of(out)
    assert manifest.kind == "frames_manifest" and manifest.schema_version == 1
    (entry,) = manifest.videos
    assert (entry.name, entry.path, entry.sha256) == (src.stem, str(src), sha256_file(src))
    assert (entry.fps, entry.frame_count, entry.width, entry.height) == (30.0, 30, 64, 48)
    assert entry.config == {"every": 1, "fps": None, "start": None, "end": None, "format": "jpg", "quality": 95}
    assert [(i.path, i.sha256) for i in manifest.meta.inputs] == [(str(src), entry.sha256)]
    assert manifest.meta.config == entry.config
    assert [f.index for f in entry.frames] == list(range(30))
    assert [f.time_s for f in entry.frames] == [i / 30.0 for i in range(30)]
    assert [f.file for f in entry.frames] == [f"{src.stem}/{src.stem}_{i:06d}.jpg" for i in range(30)]
    assert sorted(p.name for p in (out / src.stem).iterdir()) == [f"{src.stem}_{i:06d}.jpg" for i in range(30)]
    for frame in entry.frames:
        image = cv2.imread(str(out / frame.file))
        assert image.shape == (48, 64, 3)
        assert abs(float(image.mean()) - level(frame.index)) < 4, frame.file
        assert frame.sha256 == sha256_file(out / frame.file)


@pytest.mark.parametrize(
    "options,expected",
    [
        (["--every", "10"], [0, 10, 20]),
        (["--every", "7"], [0, 7, 14, 21, 28]),
        (["--fps", "10"], list(range(0, 30, 3))),
        (["--fps", "4"], [0, 8, 15, 23]),
        (["--fps", "60"], list(range(30))),
        (["--start", "0.5"], list(range(15, 30))),
        (["--end", "0.2"], [0, 1, 2, 3, 4, 5]),
        (["--start", "0.3", "--end", "0.8", "--every", "5"], [10, 15, 20]),
        (["--start", "0.35", "--every", "10"], [20]),
        (["--start", "0.5", "--fps", "5"], [18, 24]),  # ticks stay on the 0.2 s grid
        (["--end", "5"], list(range(30))),
    ],
)
def test_selection_options_pick_the_documented_frames(cli, videos, tmp_path, options, expected):
    out = tmp_path / "frames"
    result = cli("slice", videos["mp4"], "-o", out, *options)
    assert result.exit_code == 0, result.stderr
    assert indices_of(out, "walk") == expected
    (entry,) = manifest_of(out).videos
    assert [f.time_s for f in entry.frames] == [i / 30.0 for i in expected]
    assert entry.frame_count == 30


def test_png_format_and_the_slice_video_alias(cli, videos, tmp_path):
    out = tmp_path / "frames"
    result = cli("slice-video", videos["avi"], "-o", out, "--format", "PNG", "--every", "15")
    assert result.exit_code == 0, result.stderr
    files = [f.file for f in manifest_of(out).videos[0].frames]
    assert files == ["clip/clip_000000.png", "clip/clip_000015.png"]
    for file in files:
        assert (out / file).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert abs(float(cv2.imread(str(out / file)).mean()) - level(int(file[-10:-4]))) < 4


def test_quality_changes_the_jpeg(cli, videos, tmp_path):
    sizes = {}
    for quality in ("20", "100"):
        out = tmp_path / quality
        assert cli("slice", videos["avi"], "-o", out, "--end", "0.04", "--quality", quality).exit_code == 0
        sizes[quality] = (out / "clip" / "clip_000000.jpg").stat().st_size
    assert sizes["20"] < sizes["100"]


def test_several_videos_and_a_folder_in_one_call(cli, videos, tmp_path):
    folder = tmp_path / "videos"
    copy(videos["avi"], folder)
    copy(videos["text"], folder)  # not a video: skipped when scanning a folder
    extra = copy(videos["mp4"], tmp_path / "more")
    out = tmp_path / "frames"
    result = cli("slice", folder, extra, "-o", out, "--every", "10")
    assert result.exit_code == 0, result.stderr
    manifest = manifest_of(out)
    assert [v.name for v in manifest.videos] == ["clip", "walk"]
    assert [v.path for v in manifest.videos] == [str(folder / "clip.avi"), str(extra)]
    assert [[f.index for f in v.frames] for v in manifest.videos] == [[0, 10, 20], [0, 10, 20]]
    assert sorted(p.name for p in out.iterdir()) == ["clip", "frames.json", "walk"]


def test_a_later_call_merges_into_the_manifest(cli, videos, tmp_path):
    out = tmp_path / "frames"
    assert cli("slice", videos["avi"], "-o", out, "--every", "10").exit_code == 0
    first = manifest_of(out).videos[0]
    assert cli("slice", videos["mp4"], "-o", out, "--every", "15").exit_code == 0
    manifest = manifest_of(out)
    assert [v.name for v in manifest.videos] == ["clip", "walk"]
    assert manifest.videos[0] == first
    assert manifest.videos[1].config["every"] == 15
    assert [i.path for i in manifest.meta.inputs] == [str(videos["avi"]), str(videos["mp4"])]


def test_the_same_file_twice_is_sliced_once(cli, videos, tmp_path):
    out = tmp_path / "frames"
    result = cli("slice", videos["avi"], videos["avi"], "-o", out, "--every", "10")
    assert result.exit_code == 0, result.stderr
    assert [v.name for v in manifest_of(out).videos] == ["clip"]


# --- resume and overwrite -----------------------------------------------------------------------


def test_rerun_skips_frames_and_remakes_missing_or_torn_ones(cli, videos, tmp_path):
    out = tmp_path / "frames"
    assert cli("slice", videos["avi"], "-o", out, "--every", "5").exit_code == 0
    folder = out / "clip"
    before = mtimes(folder)
    first = manifest_of(out).videos[0].frames

    again = cli("slice", videos["avi"], "-o", out, "--every", "5")
    assert again.exit_code == 0
    assert "clip: 6 frames (0 written, 6 already there)" in again.stderr
    assert mtimes(folder) == before
    assert manifest_of(out).videos[0].frames == first

    (folder / "clip_000010.jpg").unlink()
    torn = folder / "clip_000020.jpg"
    torn.write_bytes(torn.read_bytes()[:100])
    (folder / ".clip_000025.jpg.abc.tmp").write_bytes(b"left by a kill")
    again = cli("slice", videos["avi"], "-o", out, "--every", "5")
    assert again.exit_code == 0
    assert "clip: 6 frames (2 written, 4 already there)" in again.stderr
    after = mtimes(folder)
    assert sorted(after) == sorted(before)
    assert [name for name in after if after[name] != before.get(name)] == ["clip_000010.jpg", "clip_000020.jpg"]
    assert manifest_of(out).videos[0].frames == first


def test_rerun_with_a_finer_selection_reuses_the_common_frames(cli, videos, tmp_path):
    out = tmp_path / "frames"
    assert cli("slice", videos["avi"], "-o", out, "--every", "10").exit_code == 0
    result = cli("slice", videos["avi"], "-o", out, "--every", "5")
    assert "clip: 6 frames (3 written, 3 already there)" in result.stderr
    assert indices_of(out, "clip") == [0, 5, 10, 15, 20, 25]


def test_complete_video_is_not_decoded_again(cli, videos, tmp_path, monkeypatch):
    out = tmp_path / "frames"
    assert cli("slice", videos["avi"], "-o", out, "--every", "10").exit_code == 0

    def must_not_decode(*args, **kwargs):
        raise AssertionError("decoded a video whose frames are all there")

    monkeypatch.setattr(slice_module, "iter_video_frames", must_not_decode)
    result = cli("slice", videos["avi"], "-o", out, "--every", "10", "--end", "5", "--quality", "50")
    assert result.exit_code == 0, result.stderr
    assert "clip: 3 frames (0 written, 3 already there)" in result.stderr
    assert manifest_of(out).videos[0].config["quality"] == 95  # the files were made at 95


def test_overwrite_rewrites_every_frame(cli, videos, tmp_path):
    out = tmp_path / "frames"
    assert cli("slice", videos["avi"], "-o", out, "--every", "10").exit_code == 0
    (out / "clip" / "clip_000010.jpg").write_bytes(b"\xff\xd8 edited by hand \xff\xd9")
    result = cli("slice", videos["avi"], "-o", out, "--every", "10", "--overwrite")
    assert "clip: 3 frames (3 written, 0 already there)" in result.stderr
    frame = manifest_of(out).videos[0].frames[1]
    assert frame.sha256 == sha256_file(out / frame.file)
    assert cv2.imread(str(out / frame.file)) is not None


def test_interrupted_run_keeps_finished_videos_and_resumes(cli, videos, tmp_path, monkeypatch):
    out = tmp_path / "frames"
    real_encode = slice_module._encode
    calls = []

    def encode_then_interrupt(*args):
        calls.append(1)
        if len(calls) == 33:  # all 30 of the first video, then 3 of the second
            raise KeyboardInterrupt
        return real_encode(*args)

    monkeypatch.setattr(slice_module, "_encode", encode_then_interrupt)
    result = cli("slice", videos["avi"], videos["mp4"], "-o", out)
    assert result.exit_code == 130
    assert [v.name for v in manifest_of(out).videos] == ["clip"]
    assert sorted(p.name for p in (out / "walk").iterdir()) == ["walk_000000.jpg", "walk_000001.jpg"]

    monkeypatch.setattr(slice_module, "_encode", real_encode)
    result = cli("slice", videos["avi"], videos["mp4"], "-o", out)
    assert result.exit_code == 0
    assert "walk: 30 frames (28 written, 2 already there)" in result.stderr
    assert [len(v.frames) for v in manifest_of(out).videos] == [30, 30]


# --- bad input: one exact line, non-zero exit, nothing half-written -----------------------------

EXTS = ".3gp, .avi, .flv, .m4v, .mkv, .mov, .mp4, .mpeg, .mpg, .mts, .ogv, .ts, .webm, .wmv"


@pytest.mark.parametrize(
    "kind,message",
    [
        ("missing", "{path}: no such video file"),
        ("text", f"{{path}}: not a video file (extension '.txt'); videos end in {EXTS}"),
        ("garbage", "{path}: cannot be read as a video (corrupt, or not a video file); check or re-encode it"),
        ("zero", "{path}: video has no frames; record or export it again"),
        ("undecodable", "{path}: no frame of this video decodes (corrupt); check or re-encode it"),
    ],
)
def test_bad_video_is_refused_before_anything_is_written(cli, videos, tmp_path, kind, message):
    path = tmp_path / "gone.mp4" if kind == "missing" else videos[kind]
    out = tmp_path / "frames"
    result = cli("slice", videos["avi"], path, "-o", out)
    assert result.exit_code == 1
    assert result.stderr == f"error: {message.format(path=path)}\n"
    assert result.stdout == ""
    assert not out.exists()


def test_truncated_video_fails_after_keeping_what_decodes(cli, videos, tmp_path):
    out = tmp_path / "frames"
    assert cli("slice", videos["avi"], "-o", out, "--every", "10").exit_code == 0
    manifest_before = (out / "frames.json").read_bytes()
    cut = videos["truncated"]
    result = cli("-q", "slice", cut, "-o", out, "--every", "5")
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {cut}: video is truncated or corrupt: only 15 of its 30 frames decode; "
        "re-encode it, or pass --end 0.50 to keep the frames that decode\n"
    )
    assert (out / "frames.json").read_bytes() == manifest_before
    written = sorted((out / "cut").iterdir())
    assert [p.name for p in written] == ["cut_000000.jpg", "cut_000005.jpg", "cut_000010.jpg"]  # 15 did not decode
    assert all(cv2.imread(str(p)) is not None for p in written)

    result = cli("slice", cut, "-o", out, "--every", "5", "--end", "0.50")
    assert result.exit_code == 0, result.stderr
    assert "cut: 3 frames (0 written, 3 already there)" in result.stderr
    assert [v.name for v in manifest_of(out).videos] == ["clip", "cut"]


def test_output_that_is_a_file(cli, videos, tmp_path):
    target = tmp_path / "frames.txt"
    target.write_text("keep me")
    result = cli("slice", videos["avi"], "-o", target)
    assert result.exit_code == 1
    assert result.stderr == f"error: {target}: exists and is a file, not a folder; choose another output path\n"
    assert target.read_text() == "keep me"


def test_output_under_a_file(cli, videos, tmp_path):
    (tmp_path / "file").write_text("")
    out = tmp_path / "file" / "frames"
    result = cli("slice", videos["avi"], "-o", out)
    assert result.exit_code == 1
    assert result.stderr == f"error: {out}: cannot create folder (Not a directory); choose a writable location\n"


def test_unwritable_output_folder(cli, videos, tmp_path, monkeypatch):
    # Tests run as root, for whom chmod does not stop writes: stand in for a read-only folder by making
    # os.access (what ensure_dir asks) say no for it.
    out = tmp_path / "frames"
    out.mkdir()
    real_access = os.access
    monkeypatch.setattr(
        os,
        "access",
        lambda p, mode: mode != os.W_OK and real_access(p, mode) if Path(p) == out else real_access(p, mode),
    )
    result = cli("slice", videos["avi"], "-o", out)
    assert result.exit_code == 1
    assert result.stderr == f"error: {out}: folder is not writable; choose a writable location\n"
    assert list(out.iterdir()) == []


def test_two_videos_with_one_stem(cli, videos, tmp_path):
    a = copy(videos["avi"], tmp_path / "a")
    b = copy(videos["mp4"], tmp_path / "b", "clip.mp4")
    result = cli("slice", a, b, "-o", tmp_path / "frames")
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: two videos would share the frames folder 'clip': {a} and {b}; "
        "rename one or slice them into different output folders\n"
    )
    assert not (tmp_path / "frames").exists()


def test_a_different_video_under_a_name_the_manifest_holds(cli, videos, tmp_path):
    out = tmp_path / "frames"
    assert cli("slice", videos["avi"], "-o", out, "--every", "10").exit_code == 0
    other = copy(videos["mp4"], tmp_path / "b", "clip.mp4")
    result = cli("slice", other, "-o", out, "--every", "10")
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {out / 'frames.json'}: already holds frames of a different video named 'clip' ({videos['avi']}); "
        "pass --overwrite to replace them, or choose another output folder\n"
    )
    result = cli("slice", other, "-o", out, "--every", "10", "--overwrite")
    assert result.exit_code == 0
    assert manifest_of(out).videos[0].path == str(other)


def test_broken_existing_manifest_is_reported_not_replaced(cli, videos, tmp_path):
    out = tmp_path / "frames"
    out.mkdir()
    (out / "frames.json").write_text("{not json")
    result = cli("slice", videos["avi"], "-o", out)
    assert result.exit_code == 1
    assert result.stderr == f"error: {out / 'frames.json'}: not valid JSON (line 1, column 2: {{}})\n".format(
        "Expecting property name enclosed in double quotes"
    )
    assert (out / "frames.json").read_text() == "{not json"


@pytest.mark.parametrize(
    "options,message",
    [
        (
            ["--every", "2", "--fps", "5"],
            "--every and --fps cannot be combined: --every keeps every Nth frame, --fps resamples by time",
        ),
        (["--every", "0"], "--every 0: must be at least 1"),
        (["--fps", "0"], "--fps 0: must be a positive number"),
        (["--start", "-1"], "--start -1: must be at least 0 seconds"),
        (["--start", "0.5", "--end", "0.5"], "--end 0.5: must be after --start (0.5)"),
        (["--format", "gif"], "--format 'gif': must be jpg or png"),
        (["--quality", "0"], "--quality 0: must be between 1 and 100"),
        (["--start", "2"], "{path}: --start/--end select no frames (the video lasts 1.00 s)"),
    ],
)
def test_bad_options(cli, videos, tmp_path, options, message):
    out = tmp_path / "frames"
    result = cli("slice", videos["avi"], "-o", out, *options)
    assert result.exit_code == 1
    assert result.stderr == f"error: {message.format(path=videos['avi'])}\n"
    assert not out.exists()


@pytest.mark.parametrize("in_a_sub_folder", [False, True], ids=["a text file", "and a video in a sub-folder"])
def test_folder_without_videos_says_what_to_give_instead(cli, videos, tmp_path, in_a_sub_folder):
    folder = tmp_path / "docs"
    copy(videos["text"], folder)
    if in_a_sub_folder:
        copy(videos["avi"], folder / "inner")
    result = cli("slice", folder, "-o", tmp_path / "frames")
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {folder}: folder holds no video files ({EXTS}); give the videos, "
        "or the folder holding them (its sub-folders are not searched)\n",
    )


def test_ffmpeg_and_opencv_stay_quiet_on_fd_2(videos, tmp_path):
    """FFmpeg and OpenCV log to fd 2 behind Python's back; only a real process shows they are silenced.
    (The CLI's own error line is checked above; this process skips the CLI to stay fast.)"""
    cut = copy(videos["avi"], tmp_path, "cut.mp4")
    cut.write_bytes(cut.read_bytes()[:5000])
    script = (
        "import sys\n"
        "from pathlib import Path\n"
        "from handover_cli.errors import InputError\n"
        "from handover_cli.io.video import iter_video_frames, probe_video\n"
        "for name in sys.argv[1:]:\n"
        "    try:\n"
        "        list(iter_video_frames(Path(name)))\n"
        "    except InputError as err:\n"
        "        print(err)\n"
    )
    paths = [cut, videos["truncated"], videos["garbage"], videos["undecodable"], tmp_path / "missing.avi"]
    result = subprocess.run(
        [sys.executable, "-c", script, *map(str, paths)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0
    assert result.stderr == ""
    assert len(result.stdout.splitlines()) == len(paths)


# --- the reader on its own ----------------------------------------------------------------------


def test_reader_yields_rgb_frames_with_index_and_time(videos):
    frames = list(iter_video_frames(videos["mp4"], every=10))
    assert [(i, t) for i, t, _ in frames] == [(0, 0.0), (10, 10 / 30), (20, 20 / 30)]
    for index, _, rgb in frames:
        assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8
        assert abs(float(rgb.mean()) - level(index)) < 4


def test_reader_reads_past_a_frame_count_that_is_too_low(videos):
    info = replace(probe_video(videos["avi"]), frame_count=20)
    reader = iter_video_frames(videos["avi"], every=10, info=info)
    assert [i for i, _, _ in reader] == [0, 10, 20]
    assert (reader.complete, reader.decoded) == (True, 30)


@pytest.mark.parametrize("declared,truncated", [(31, False), (32, True)])
def test_reader_tolerates_a_count_one_too_high(videos, declared, truncated):
    info = replace(probe_video(videos["avi"]), frame_count=declared)
    reader = iter_video_frames(videos["avi"], every=10, info=info)
    if truncated:
        with pytest.raises(TruncatedVideoError) as caught:
            list(reader)
        assert caught.value.decoded == 30
    else:
        assert [i for i, _, _ in reader] == [0, 10, 20]


def test_reader_raises_truncation_only_after_the_good_frames(videos):
    seen = []
    with pytest.raises(TruncatedVideoError) as caught:
        for index, _, _ in iter_video_frames(videos["truncated"], every=5):
            seen.append(index)
    assert seen == [0, 5, 10]
    assert (caught.value.decoded, caught.value.info.frame_count) == (15, 30)


def test_reader_with_an_end_before_the_damage_does_not_fail(videos):
    reader = iter_video_frames(videos["truncated"], every=5, end=0.4)
    assert [i for i, _, _ in reader] == [0, 5, 10]
    assert not reader.complete


def test_probe_counts_by_decoding_when_the_container_has_no_count(videos, monkeypatch):
    real = cv2.VideoCapture

    class CountlessCapture:
        def __init__(self, *args):
            self._capture = real(*args)

        def get(self, prop):
            return -1.0 if prop == cv2.CAP_PROP_FRAME_COUNT else self._capture.get(prop)

        def __getattr__(self, name):
            return getattr(self._capture, name)

    monkeypatch.setattr(video_module.cv2, "VideoCapture", CountlessCapture)
    assert probe_video(videos["mp4"]) == VideoInfo(videos["mp4"], 30.0, 30, 64, 48)


def test_select_indices_on_a_29_97_fps_video():
    info = VideoInfo(Path("x.mp4"), 30000 / 1001, 300, 64, 48)
    assert select_indices(info, fps=10, end=1.01) == list(range(0, 31, 3))
    assert select_indices(info, every=7, start=1.0, end=2.0) == [35, 42, 49, 56]
    assert select_indices(info, fps=1)[-1] == 270


def test_select_indices_checks_its_options():
    info = VideoInfo(Path("x.mp4"), 30.0, 30, 64, 48)
    with pytest.raises(InputError, match="cannot be combined"):
        select_indices(info, every=3, fps=2.0)


def test_stage_returns_the_manifest_it_wrote(videos, tmp_path):
    out = tmp_path / "frames"
    manifest = slice_videos([videos["avi"]], out, every=10)
    assert manifest == FramesManifest.model_validate(json.loads((out / "frames.json").read_text()))
