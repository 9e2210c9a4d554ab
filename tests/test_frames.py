from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from PIL import Image

from handover_cli.errors import InputError
from handover_cli.io import frame_sources, images, video
from handover_cli.io.frame_sources import (
    ImageTask,
    SliceOptions,
    iter_frames,
    load_image_frame,
    parse_frame_index,
    plan_frames,
)
from handover_cli.io.images import decode_image
from handover_cli.io.store import atomic_write_json, sha256_file
from handover_cli.schemas import (
    FramesManifest,
    ManifestFrame,
    ManifestVideo,
)


def png_bytes(image: Image.Image, **params) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", **params)
    return buffer.getvalue()


def write_png(path: Path, rgb=(10, 20, 30), size=(8, 6)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, rgb).save(path)
    return path


def keys(plan) -> list[str]:
    return list(plan.keys())


# --- decoding odd formats -------------------------------------------------------------------------


def test_rgb_png_is_decoded_exactly():
    pixels = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    decoded = decode_image(png_bytes(Image.fromarray(pixels)))
    assert decoded.rgb.dtype == np.uint8
    assert np.array_equal(decoded.rgb, pixels)
    assert (decoded.width, decoded.height, decoded.scale) == (5, 4, (1.0, 1.0))


def test_grayscale_becomes_three_equal_channels():
    grey = np.array([[0, 100], [200, 255]], dtype=np.uint8)
    rgb = decode_image(png_bytes(Image.fromarray(grey, mode="L"))).rgb
    assert rgb.shape == (2, 2, 3)
    assert np.array_equal(rgb, np.repeat(grey[:, :, None], 3, axis=2))


def test_sixteen_bit_grey_is_scaled_not_clipped():
    grey = np.array([[0, 257], [32896, 65535]], dtype=np.uint16)
    rgb = decode_image(png_bytes(Image.fromarray(grey))).rgb
    assert rgb[:, :, 0].tolist() == [[0, 1], [128, 255]]
    assert np.array_equal(rgb[:, :, 0], rgb[:, :, 2])


def test_sixteen_bit_colour_png_keeps_channel_order(tmp_path):
    bgr = np.zeros((2, 2, 3), dtype=np.uint16)
    bgr[..., 2] = 65535  # red, in OpenCV's BGR order
    cv2.imwrite(str(tmp_path / "c16.png"), bgr)
    rgb = decode_image((tmp_path / "c16.png").read_bytes()).rgb
    assert rgb[0, 0].tolist() == [255, 0, 0]


def test_rgba_drops_alpha_and_keeps_colours():
    rgba = np.array([[[10, 20, 30, 0], [40, 50, 60, 255]]], dtype=np.uint8)
    rgb = decode_image(png_bytes(Image.fromarray(rgba, mode="RGBA"))).rgb
    assert rgb.tolist() == [[[10, 20, 30], [40, 50, 60]]]


def test_grey_with_alpha():
    la = Image.fromarray(np.array([[[7, 0], [9, 255]]], dtype=np.uint8), mode="LA")
    assert decode_image(png_bytes(la)).rgb.tolist() == [[[7, 7, 7], [9, 9, 9]]]


def test_palette_images_are_looked_up():
    palette = Image.new("P", (2, 1))
    palette.putpalette([255, 0, 0, 0, 0, 255] + [0] * 762)
    palette.putdata([0, 1])
    assert decode_image(png_bytes(palette)).rgb.tolist() == [[[255, 0, 0], [0, 0, 255]]]
    assert decode_image(png_bytes(palette, transparency=0)).rgb.tolist() == [[[255, 0, 0], [0, 0, 255]]]


def test_bilevel_image():
    bilevel = Image.new("1", (2, 1), 0)
    bilevel.putpixel((0, 0), 1)
    assert decode_image(png_bytes(bilevel)).rgb.tolist() == [[[255, 255, 255], [0, 0, 0]]]


def test_exif_orientation_is_applied():
    # Stored 40 wide x 20 high: left half red, right half blue. Orientation 6 = shown turned 90 degrees clockwise,
    # so a viewer shows 20 wide x 40 high with red on top.
    stored = np.zeros((20, 40, 3), dtype=np.uint8)
    stored[:, :20] = (255, 0, 0)
    stored[:, 20:] = (0, 0, 255)
    exif = Image.Exif()
    exif[0x0112] = 6
    buffer = io.BytesIO()
    Image.fromarray(stored).save(buffer, format="JPEG", quality=95, exif=exif.tobytes())
    decoded = decode_image(buffer.getvalue())
    assert decoded.rgb.shape == (40, 20, 3)
    assert (decoded.width, decoded.height) == (20, 40)
    top, bottom = decoded.rgb[5, 10].astype(int), decoded.rgb[35, 10].astype(int)
    assert top[0] > 200 and top[2] < 60
    assert bottom[2] > 200 and bottom[0] < 60


def test_large_image_is_decoded_reduced_with_its_scale(monkeypatch):
    monkeypatch.setattr(images, "DECODE_MAX_SIDE", 64)
    decoded = decode_image(png_bytes(Image.new("RGB", (200, 100), (1, 2, 3))))
    assert decoded.rgb.shape == (32, 64, 3)
    assert (decoded.width, decoded.height) == (200, 100)
    assert decoded.scale == (200 / 64, 100 / 32)
    assert decoded.rgb[0, 0].tolist() == [1, 2, 3]


def test_too_many_pixels_is_a_status(monkeypatch):
    monkeypatch.setattr(images, "MAX_PIXELS", 100)
    with pytest.raises(images.DecodeError) as err:
        decode_image(png_bytes(Image.new("RGB", (20, 10))))
    assert str(err.value) == "image too large (20x10 = 200 pixels; limit 100)"


def _png_header_only(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", zlib.compress(b""))
        + _png_chunk(b"IEND", b"")
    )


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def test_decompression_bomb_header_is_a_status_not_a_crash():
    with pytest.raises(images.DecodeError) as err:
        decode_image(_png_header_only(30000, 30000))
    assert str(err.value).startswith("image too large (")


@pytest.mark.parametrize(
    "data,status",
    [
        (b"", "empty file (0 bytes)"),
        (b"this is not an image", "cannot decode image (not an image format Pillow can read)"),
    ],
)
def test_undecodable_bytes(data, status):
    with pytest.raises(images.DecodeError) as err:
        decode_image(data)
    assert str(err.value).startswith(status)


def test_truncated_jpeg_is_a_status():
    buffer = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(buffer, "JPEG")
    with pytest.raises(images.DecodeError) as err:
        decode_image(buffer.getvalue()[:600])
    assert str(err.value).startswith("cannot decode image (OSError: ")


def test_frame_records_carry_identity_hash_and_status(tmp_path):
    good = write_png(tmp_path / "v" / "v_000007.png", size=(8, 6))
    (tmp_path / "v" / "v_000008.png").write_bytes(b"")
    frame = load_image_frame(ImageTask("v", 7, 0.7, good), tmp_path)
    assert frame.record.model_dump(exclude={"object_detection", "keypoint_detection", "head_pose_estimation"}) == {
        "video_name": "v",
        "frame": 7,
        "name": None,
        "file": "v/v_000007.png",
        "sha256": sha256_file(good),
        "width": 8,
        "height": 6,
        "time_s": 0.7,
        "status": "ok",
        "label": None,
    }
    empty = load_image_frame(ImageTask("v", 8, None, tmp_path / "v" / "v_000008.png"), tmp_path)
    assert (empty.rgb, empty.record.status) == (None, "error: empty file (0 bytes)")
    missing = load_image_frame(ImageTask("v", 9, None, tmp_path / "v" / "gone.png"), tmp_path)
    assert missing.record.status == "error: file missing"
    assert missing.record.sha256 is None


# --- planning: folders, manifests, files ----------------------------------------------------------


def test_folder_video_names_and_indices(tmp_path):
    root = tmp_path / "frames"
    write_png(root / "a" / "a_000010.png")
    write_png(root / "a" / "a_000002.png")
    write_png(root / "b" / "c" / "shot-7.jpg")
    write_png(root / "loose_3.png")
    (root / "notes.txt").write_text("hello")
    (root / ".DS_Store").write_text("x")
    write_png(root / ".hidden" / "x_1.png")
    plan = plan_frames([root])
    assert keys(plan) == ["a/2", "a/10", "b/c/7", "frames/3"]
    assert plan.skipped == [root / "notes.txt"]
    assert len(plan) == 4


def test_a_file_without_a_number_or_repeating_one_is_named_and_ordered_after_the_numbered_frames(tmp_path):
    write_png(tmp_path / "v" / "img2.png")
    write_png(tmp_path / "v" / "img10.png")
    write_png(tmp_path / "v" / "cover.png")
    write_png(tmp_path / "w" / "x_5.png")
    write_png(tmp_path / "w" / "y_5.png")  # named alike as x_5 (one each): the first in order keeps 5
    plan = plan_frames([tmp_path])
    files = [task.path.name for task in plan.tasks]
    assert keys(plan) == ["v/2", "v/10", "v/cover.png", "w/5", "w/y_5.png"]
    assert [task.frame for task in plan.tasks] == [2, 10, 11, 5, 6]
    assert files == ["img2.png", "img10.png", "cover.png", "x_5.png", "y_5.png"]


def test_parse_frame_index():
    assert parse_frame_index(Path("a_000123.jpg")) == 123
    assert parse_frame_index(Path("frame42.png")) == 42
    assert parse_frame_index(Path("photo.png")) is None


def test_manifest_gives_names_indices_and_times(tmp_path):
    root = tmp_path / "frames"
    first = write_png(root / "clip" / "clip_000000.png")
    write_png(root / "clip" / "clip_000010.png")
    write_png(root / "clip" / "not_in_manifest.png")
    manifest = FramesManifest(
        videos=[
            ManifestVideo(
                name="clip", path="clip.mp4", sha256="0" * 64, fps=10.0, frame_count=20, width=8, height=6,
                frames=[
                    ManifestFrame(index=0, time_s=0.0, file="clip/clip_000000.png", sha256=sha256_file(first)),
                    ManifestFrame(index=10, time_s=1.0, file="clip/clip_000010.png", sha256="1" * 64),
                    ManifestFrame(index=20, time_s=2.0, file="clip/clip_000020.png", sha256="2" * 64),
                ],
            )
        ]
    )  # fmt: skip
    atomic_write_json(root / "frames.json", manifest)
    plan = plan_frames([root])
    assert keys(plan) == ["clip/0", "clip/10", "clip/20"]
    records = [frame.record for frame in iter_frames(plan, tmp_path)]
    assert [(r.time_s, r.file, r.status) for r in records] == [
        (0.0, "frames/clip/clip_000000.png", "ok"),
        (1.0, "frames/clip/clip_000010.png", "ok"),
        (2.0, "frames/clip/clip_000020.png", "error: file missing"),
    ]


def test_image_files_take_their_folder_name(tmp_path):
    a = write_png(tmp_path / "a" / "a_000004.png")
    b = write_png(tmp_path / "b" / "pic.png")
    plan = plan_frames([b, a, a])
    assert keys(plan) == ["a/4", "b/pic.png"]
    write_png(tmp_path / "f" / "v" / "v_1.png")
    assert keys(plan_frames([tmp_path / "f", b])) == ["v/1", "b/pic.png"]
    assert keys(plan_frames([b, tmp_path / "f"])) == ["b/pic.png", "v/1"]


def test_a_bad_manifest_is_one_line(tmp_path):
    (tmp_path / "frames.json").write_text('{"kind": "feature_store"}')
    with pytest.raises(InputError) as err:
        plan_frames([tmp_path])
    assert str(err.value) == (
        f"{tmp_path / 'frames.json'}: not a frames manifest (kind 'feature_store'); "
        "give the frames.json `handover slice` wrote"
    )


def test_same_key_from_two_files_is_refused(tmp_path):
    one = write_png(tmp_path / "x" / "v" / "v_1.png")
    two = write_png(tmp_path / "y" / "v" / "v_1.png")
    with pytest.raises(InputError) as err:
        plan_frames([tmp_path / "x", tmp_path / "y"])
    assert str(err.value) == (
        f"frame v/1 comes from both {one} and {two}; give inputs whose folder or video names differ"
    )


def test_input_errors(tmp_path):
    with pytest.raises(InputError) as err:
        plan_frames([tmp_path / "nope"])
    assert str(err.value) == f"{tmp_path / 'nope'}: no such file or folder"
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError) as err:
        plan_frames([tmp_path / "notes.txt"])
    assert str(err.value).startswith(f"{tmp_path / 'notes.txt'}: not an image (.bmp, .gif, ")
    assert str(err.value).endswith("; give frames folders, images or videos")


def test_zero_usable_inputs(tmp_path):
    advice = "give frames folders, image files or videos"
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError) as err:
        plan_frames([tmp_path / "empty"])
    assert str(err.value) == f"no frames to extract: no images or videos in {tmp_path / 'empty'}; {advice}"
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.txt").write_text("x")
    (tmp_path / "docs" / "b.mp4").write_text("x")
    with pytest.raises(InputError) as err:
        plan_frames([tmp_path / "docs"])
    assert str(err.value) == (
        f"no frames to extract: no images or videos in {tmp_path / 'docs'} "
        f"(2 files skipped as not images, e.g. {tmp_path / 'docs' / 'a.txt'}); {advice}"
    )


# --- iterating ------------------------------------------------------------------------------------


def test_workers_yield_the_same_frames_in_order(tmp_path):
    for i in range(12):
        write_png(tmp_path / "v" / f"v_{i:03d}.png", rgb=(i, 2 * i, 3 * i))
    (tmp_path / "v" / "v_012.png").write_bytes(b"broken")
    plan = plan_frames([tmp_path / "v"])
    inline = list(iter_frames(plan, tmp_path))
    threaded = list(iter_frames(plan, tmp_path, workers=3, ahead=2))
    assert [f.record for f in inline] == [f.record for f in threaded]
    assert [int(f.rgb[0, 0, 0]) for f in threaded[:12]] == list(range(12))
    assert threaded[12].record.status.startswith("error: cannot decode image")


def test_skipped_frames_are_hashed_not_decoded(tmp_path):
    first = write_png(tmp_path / "v" / "v_0.png")
    write_png(tmp_path / "v" / "v_1.png", rgb=(1, 1, 1))
    plan = plan_frames([tmp_path / "v"])
    done = {("v/0", sha256_file(first))}
    out = list(iter_frames(plan, tmp_path, workers=2, skip=lambda key, sha: (key, sha) in done))
    assert [(f.skipped, f.rgb is None) for f in out] == [(True, True), (False, False)]


def test_an_error_while_planning_ahead_reaches_the_consumer(tmp_path, monkeypatch):
    write_png(tmp_path / "v" / "v_0.png")
    plan = plan_frames([tmp_path / "v"])

    def broken_jobs(*args):
        raise InputError("boom")
        yield  # pragma: no cover

    monkeypatch.setattr(frame_sources, "_jobs", broken_jobs)
    with pytest.raises(InputError, match="boom"):
        list(iter_frames(plan, tmp_path, workers=2))


def _fake_video(tmp_path: Path, decodable: int, frame_count: int) -> SimpleNamespace:
    info = video.VideoInfo(path=tmp_path / "clip.mp4", fps=10.0, frame_count=frame_count, width=4, height=2)

    def iter_video_frames(path, every=1, fps=None, start=None, end=None):
        for index in range(0, decodable, every):
            yield index, index / 10.0, np.full((2, 4, 3), index, dtype=np.uint8)
        raise video.TruncatedVideoError(info, decodable)

    return SimpleNamespace(
        VIDEO_EXTENSIONS=video.VIDEO_EXTENSIONS,
        TruncatedVideoError=video.TruncatedVideoError,
        probe_video=lambda path: info,
        select_indices=lambda info, every=1, fps=None, start=None, end=None: list(range(0, frame_count, every)),
        iter_video_frames=iter_video_frames,
    )


def test_video_frames_and_a_truncated_tail(tmp_path, monkeypatch):
    (tmp_path / "clip.mp4").write_bytes(b"stand-in")
    monkeypatch.setattr(frame_sources, "_video_module", lambda: _fake_video(tmp_path, decodable=5, frame_count=8))
    plan = plan_frames([tmp_path / "clip.mp4"], SliceOptions(every=2))
    assert keys(plan) == ["clip/0", "clip/2", "clip/4", "clip/6"]
    out = list(iter_frames(plan, tmp_path, workers=1))
    assert [(f.record.key, f.record.time_s, f.record.status) for f in out] == [
        ("clip/0", 0.0, "ok"),
        ("clip/2", 0.2, "ok"),
        ("clip/4", 0.4, "ok"),
        ("clip/6", None, "error: video truncated: only its first 5 frames decode"),
    ]
    assert out[1].record.file == "clip.mp4"
    assert out[1].record.sha256 == frame_sources.sha256_bytes(np.full((2, 4, 3), 2, dtype=np.uint8).tobytes())
    assert (out[1].record.width, out[1].record.height) == (4, 2)


def test_a_real_video_is_sliced_in_memory(tmp_path):
    path = tmp_path / "walk.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    for i in range(6):
        writer.write(np.full((24, 32, 3), 40 * i, dtype=np.uint8))
    writer.release()
    plan = plan_frames([path], SliceOptions(every=2))
    out = list(iter_frames(plan, tmp_path, workers=2))
    assert [(f.record.key, f.record.time_s) for f in out] == [("walk/0", 0.0), ("walk/2", 0.2), ("walk/4", 0.4)]
    assert [abs(int(f.rgb[5, 5, 0]) - 40 * i) <= 4 for f, i in zip(out, (0, 2, 4), strict=True)] == [True] * 3


def _manifest_of(root: Path, entries: list[tuple[int, float, str]]) -> Path:
    for _index, _time, file in entries:
        write_png(root / file)
    frames_ = [ManifestFrame(index=i, time_s=t, file=f, sha256="0" * 64) for i, t, f in entries]
    video_ = ManifestVideo(
        name="clip", path="clip.mp4", sha256="0" * 64, fps=25.0, frame_count=100, width=8, height=6, frames=frames_
    )
    atomic_write_json(root / "frames.json", FramesManifest(videos=[video_]))
    return root / "frames.json"


@pytest.mark.parametrize(
    "entries,message",
    [
        (
            [(0, 0.0, "clip/a.png"), (40, 1.6, "clip/b.png"), (40, 1.6, "clip/b.png")],
            "video clip: index 40 appears twice; give the frames.json `handover slice` wrote",
        ),
        (
            [(0, 0.0, "clip/a.png"), (40, 1.6, "clip/b.png"), (41, 1.64, "clip/b.png")],
            "video clip: index 41 names the file of clip index 40 (clip/b.png); each frame has a file of its own: "
            "give the frames.json `handover slice` wrote",
        ),
    ],
)
def test_a_manifest_entry_repeated_or_sharing_a_file_is_refused_not_dropped(tmp_path, entries, message):
    manifest = _manifest_of(tmp_path, entries)
    with pytest.raises(InputError) as err:
        plan_frames([tmp_path])
    assert str(err.value) == f"{manifest}: {message}"


def test_a_manifest_out_of_index_order_is_planned_in_index_order(tmp_path):
    _manifest_of(tmp_path, [(10, 0.4, "clip/b.png"), (0, 0.0, "clip/a.png"), (20, 0.8, "clip/c.png")])
    plan = plan_frames([tmp_path])
    assert [(task.key, task.time_s) for task in plan.tasks] == [("clip/0", 0.0), ("clip/10", 0.4), ("clip/20", 0.8)]


# --- a plain folder's frames are keyed by file name, never by position ------------------------------------------------


def test_adding_a_file_to_a_plain_folder_moves_no_other_frame_key(tmp_path):
    write_png(tmp_path / "cam" / "a.png")
    write_png(tmp_path / "cam" / "b.png")
    assert keys(plan_frames([tmp_path / "cam"])) == ["cam/a.png", "cam/b.png"]
    write_png(tmp_path / "cam" / "aa.png")
    write_png(tmp_path / "cam" / "b.jpg")  # same stem, other file: its own key
    assert keys(plan_frames([tmp_path / "cam"])) == ["cam/a.png", "cam/aa.png", "cam/b.jpg", "cam/b.png"]


def test_a_numbered_folder_keeps_its_index_keys_when_an_unnumbered_or_repeated_number_file_is_added(tmp_path):
    """Such a file is keyed by its name; the numbered files keep their numbers as keys."""
    for index in (0, 10, 20):
        write_png(tmp_path / "cam" / f"cam_{index:06d}.png")
    assert keys(plan_frames([tmp_path / "cam"])) == ["cam/0", "cam/10", "cam/20"]
    write_png(tmp_path / "cam" / "cover.png")
    write_png(tmp_path / "cam" / "copy_000010.png")  # repeats 10: cam_000010.png is named like the folder
    write_png(tmp_path / "cam" / "cam_000010.jpg")  # so is this one, but not in its suffix
    assert keys(plan_frames([tmp_path / "cam"])) == [
        "cam/0", "cam/10", "cam/20", "cam/cam_000010.jpg", "cam/copy_000010.png", "cam/cover.png",
    ]  # fmt: skip
