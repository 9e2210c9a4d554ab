"""`extract --shard K/N` and `handover merge`: the shards of a plan cover it once, and merge back to one run's store."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fake_perception import CONFIG, fake_modules, frames_of, make_frames
from helpers import write_video
from hypothesis import given
from hypothesis import strategies as st

from handover_cli import __version__
from handover_cli.errors import InputError, OutputError
from handover_cli.io.frame_sources import plan_frames
from handover_cli.perception.run_settings import slice_options
from handover_cli.perception.shards import parse_shard, shard_of_key, shard_plan
from handover_cli.schemas import load_feature_store
from handover_cli.stages.extract import extract, extract_config, merge_stores
from handover_cli.stages.extract.merge import TOLERANCE

SHADES = tuple(range(10, 130, 10))  # 12 frames


def _shards(tmp_path: Path, frames_dir: Path, n: int, config=CONFIG, folder: str = "shards") -> list[Path]:
    paths = []
    for k in range(1, n + 1):
        path = tmp_path / folder / f"part{k}.json"
        extract([frames_dir], path, config.model_copy(update={"shard": f"{k}/{n}"}), modules=fake_modules())
        paths.append(path)
    return paths


def _store_view(path: Path) -> dict:
    """What must match between a merged store and one run's: frames, config, models, classes, inputs."""
    store = load_feature_store(path)
    return {
        "frames": frames_of(path),
        "config": store.meta.config,
        "models": store.meta.models,
        "classes": store.meta.object_classes,
        "inputs": [(Path(i.path).name, i.sha256) for i in store.meta.inputs],
    }


def test_the_shards_of_a_plan_cover_it_exactly_once(tmp_path):
    plan = plan_frames([make_frames(tmp_path, shades=SHADES)])
    parts = [list(shard_plan(plan, f"{k}/3").keys()) for k in (1, 2, 3)]
    assert sorted(key for part in parts for key in part) == sorted(plan.keys())
    assert all(part for part in parts)
    assert [key for key in plan.keys() if key in parts[1]] == parts[1]  # each shard keeps the plan's order


def test_a_shard_is_chosen_by_key_with_a_stable_hash():
    # Pinned: the same on every machine, run and Python (sha256 of the key, never the salted hash()).
    assert [shard_of_key(f"clip/{i}", 4) for i in range(8)] == [2, 2, 4, 2, 2, 2, 4, 4]


@given(st.text(min_size=1, max_size=30), st.integers(1, 50))
def test_every_key_lands_in_one_of_the_n_shards(key, n):
    assert 1 <= shard_of_key(key, n) <= n


@pytest.mark.parametrize(
    "text,message",
    [
        ("0/4", "--shard 0/4: K must be 1 to N and N 1 to 100000"),
        ("5/4", "--shard 5/4: K must be 1 to N and N 1 to 100000"),
        ("1-4", "--shard 1-4: give K/N, e.g. 1/4 for the first of 4 shards"),
    ],
)
def test_bad_shards_are_one_line(text, message):
    with pytest.raises(InputError) as err:
        extract_config(shard=text)
    assert str(err.value) == message
    assert parse_shard("2/4") == (2, 4)


def test_merged_shard_stores_equal_one_local_run(tmp_path):
    frames_dir = make_frames(tmp_path, shades=SHADES)
    extract([frames_dir], tmp_path / "whole.json", CONFIG, modules=fake_modules())
    parts = _shards(tmp_path, frames_dir, 3, folder="elsewhere")  # another folder: files are rebased
    assert sum(len(load_feature_store(p).frames) for p in parts) == len(SHADES)
    summary = merge_stores(list(reversed(parts)), tmp_path / "all.json")
    assert (summary.frames, summary.stores, summary.duplicates) == (len(SHADES), 3, 0)
    assert _store_view(tmp_path / "all.json") == _store_view(tmp_path / "whole.json")


def test_merge_keeps_labels_and_identical_duplicates(tmp_path, cli):
    frames_dir = make_frames(tmp_path, shades=SHADES[:4])
    second, first = sorted(_shards(tmp_path, frames_dir, 2), key=lambda p: len(load_feature_store(p).frames))
    data = json.loads(first.read_text())
    data["frames"][0]["label"] = 1
    first.write_text(json.dumps(data))
    result = cli("merge", first, second, first, "-o", tmp_path / "all.json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["duplicates"] == len(data["frames"])
    merged = load_feature_store(tmp_path / "all.json").by_key()
    assert merged[data["frames"][0]["video_name"] + "/" + str(data["frames"][0]["frame"])].label == 1


def test_merge_refuses_other_settings_classes_and_disagreeing_frames(tmp_path, cli):
    frames_dir = make_frames(tmp_path, shades=SHADES[:6])
    first, second = _shards(tmp_path, frames_dir, 2)
    other = tmp_path / "other.json"
    changed = CONFIG.model_copy(update={"object_score": 0.5, "shard": "2/2"})
    extract([frames_dir], other, changed, modules=fake_modules())
    result = cli("merge", first, other, "-o", tmp_path / "all.json")
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {other}: made with other settings (object_score: 0.5 vs 0.85) than {first}; "
        "merge only the parts of one run\n"
    )
    data = json.loads(second.read_text())
    data["meta"]["object_classes"] = ["banana"]
    second.write_text(json.dumps(data))
    result = cli("merge", first, second, "-o", tmp_path / "all.json")
    assert result.stderr == (
        f"error: {second}: made with other object classes (banana vs apple) than {first}; "
        "merge only the parts of one run\n"
    )
    full = max(first, other, key=lambda p: len(load_feature_store(p).frames))
    data = json.loads(full.read_text())
    data["frames"][0]["label"] = 0
    relabelled = full.with_name("relabelled.json")
    relabelled.write_text(json.dumps(data))
    key = f"{data['frames'][0]['video_name']}/{data['frames'][0]['frame']}"
    result = cli("merge", full, relabelled, "-o", tmp_path / "all.json")
    assert result.stderr == (
        f"error: frame {key}: {full} and {relabelled} disagree on its label; "
        "relabel one of them, or merge stores of one run\n"
    )
    assert not (tmp_path / "all.json").exists()


def test_merge_refuses_other_models_and_an_existing_output(tmp_path):
    frames_dir = make_frames(tmp_path, shades=SHADES[:4])
    first, second = _shards(tmp_path, frames_dir, 2)
    data = json.loads(second.read_text())
    data["meta"]["models"][0]["weights"] = "finetuned"
    second.write_text(json.dumps(data))
    with pytest.raises(InputError) as err:
        merge_stores([first, second], tmp_path / "all.json")
    assert str(err.value) == (
        f"{second}: made with other models or weights (fake-object (finetuned), fake-keypoints (none), "
        f"fake-headpose (none) vs fake-object (none), fake-keypoints (none), fake-headpose (none)) than {first}; "
        "merge only the parts of one run"
    )
    with pytest.raises(OutputError) as err:
        merge_stores([first], first)
    assert str(err.value) == f"{first}: exists; pass --overwrite to replace it"


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_merge_into_a_folder_asks_for_a_file_path_in_it(tmp_path, cli, overwrite):
    frames_dir = make_frames(tmp_path, shades=SHADES[:2])
    (first,) = _shards(tmp_path, frames_dir, 1)
    folder = tmp_path / "merged"
    folder.mkdir()
    result = cli("merge", first, "-o", folder, *overwrite)
    assert (result.exit_code, result.stdout, result.stderr) == (
        1,
        "",
        f"error: {folder}: is a folder; give the feature store's file path, e.g. {folder / 'feats.json'}\n",
    )


def test_an_empty_shard_writes_an_empty_store_that_merges(tmp_path):
    frames_dir = make_frames(tmp_path, shades=SHADES[:1])
    extract([frames_dir], tmp_path / "whole.json", CONFIG, modules=fake_modules())
    parts = _shards(tmp_path, frames_dir, 3)
    assert sorted(len(load_feature_store(p).frames) for p in parts) == [0, 0, 1]
    merge_stores(parts, tmp_path / "all.json")
    assert _store_view(tmp_path / "all.json") == _store_view(tmp_path / "whole.json")


def test_video_shards_decode_only_their_frames_and_merge_to_one_run(tmp_path):
    video = write_video(tmp_path / "walk.avi", "MJPG", n=12)
    config = CONFIG.model_copy(update={"every": 2})
    extract([video], tmp_path / "whole.json", config, modules=fake_modules())
    parts = _shards(tmp_path, video, 3, config=config)
    plan = plan_frames([video], slice_options(config))
    assert [len(load_feature_store(p).frames) for p in parts] == [
        len(list(shard_plan(plan, f"{k}/3").keys())) for k in (1, 2, 3)
    ]
    merge_stores(parts, tmp_path / "all.json")
    assert _store_view(tmp_path / "all.json") == _store_view(tmp_path / "whole.json")


@pytest.mark.parametrize(
    ("field", "held", "other"),
    [("width", 10000, 10001), ("height", 100000, 100001), ("time_s", 1000.0, 1000.01)],
)
def test_merge_compares_all_but_the_models_floats_exactly(tmp_path, cli, field, held, other):
    # 10000 and 10001 are within the 1e-4 relative tolerance, which only the floats batching moves may use.
    frames_dir = make_frames(tmp_path, shades=SHADES[:1])
    extract([frames_dir], tmp_path / "run.json", CONFIG, modules=fake_modules())
    data = json.loads((tmp_path / "run.json").read_text())
    paths = []
    for name, value in (("a.json", held), ("b.json", other)):
        data["frames"][0][field] = value
        (tmp_path / name).write_text(json.dumps(data))
        paths.append(tmp_path / name)
    key = load_feature_store(paths[0]).frames[0].key
    result = cli("merge", *paths, "-o", tmp_path / "all.json")
    assert result.stderr == (
        f"error: frame {key}: {paths[0]} and {paths[1]} disagree on its {field} ({held!r} vs {other!r}); they hold "
        "other detections of it: merge stores whose frames do not overlap, e.g. the --shard K/N parts of one run\n"
    )
    assert result.exit_code == 1


# --- shards of another version, and frames two runs hold with float noise ---------------------------------------------


def _shard_and_whole(tmp_path: Path) -> tuple[Path, Path, dict]:
    frames_dir = make_frames(tmp_path, shades=(10, 20, 30, 40))
    whole, shard = tmp_path / "whole.json", tmp_path / "shard.json"
    extract([frames_dir], whole, CONFIG, modules=fake_modules())
    extract([frames_dir], shard, CONFIG.model_copy(update={"shard": "1/3"}), modules=fake_modules())  # clip/0, /3
    return whole, shard, json.loads(shard.read_text())


def test_merge_refuses_a_shard_of_another_toolkit_version(tmp_path, cli):
    whole, shard, data = _shard_and_whole(tmp_path)
    data["meta"]["toolkit_version"] = "0.0.9"
    shard.write_text(json.dumps(data))
    result = cli("merge", whole, shard, "-o", tmp_path / "all.json")
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: {shard}: made with another toolkit version (handover 0.0.9 vs {__version__}) than {whole}; "
        "merge only the parts of one run\n",
    )


def test_merge_takes_a_frame_two_runs_hold_with_float_noise_as_one(tmp_path, cli):
    # Head-pose yaw differs by about 2e-5 between a shard and the whole run (another batch make-up): the same frame.
    whole, shard, data = _shard_and_whole(tmp_path)
    data["frames"][0]["head_pose_estimation"]["predictions"][1]["yaw"] += 2e-5
    data["frames"][0]["keypoint_detection"]["pred_keypoints"][0][0][0] += 4e-4
    shard.write_text(json.dumps(data))
    result = cli("merge", whole, shard, "-o", tmp_path / "all.json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["duplicates"] == len(data["frames"])
    merged = json.loads((tmp_path / "all.json").read_text())["frames"]
    assert merged == json.loads(whole.read_text())["frames"]  # the first store's record is kept


def test_merge_refuses_a_frame_beyond_float_noise_and_says_why(tmp_path, cli):
    whole, shard, data = _shard_and_whole(tmp_path)
    yaw = data["frames"][0]["head_pose_estimation"]["predictions"][1]["yaw"]
    data["frames"][0]["head_pose_estimation"]["predictions"][1]["yaw"] = yaw + 1.5
    shard.write_text(json.dumps(data))
    key = f"{data['frames'][0]['video_name']}/{data['frames'][0]['frame']}"
    result = cli("merge", whole, shard, "-o", tmp_path / "all.json")
    assert (result.exit_code, result.stderr) == (
        1,
        f"error: frame {key}: {whole} and {shard} disagree on its head_pose_estimation.predictions[1].yaw "
        f"({yaw!r} vs {yaw + 1.5!r}), beyond float noise (±{TOLERANCE['abs_tol']:g} or "
        f"{TOLERANCE['rel_tol']:g} relative); they hold other detections of it: merge stores whose frames do not "
        "overlap, e.g. the --shard K/N parts of one run\n",
    )
