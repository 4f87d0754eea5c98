"""A built sample checked against an independent recomputation from the raw files: pose, images, labels."""
import gzip
import json
import math

import numpy as np
import pyarrow.dataset as pads
import pytest
import yaml

from dataforge.builder import build
from dataforge.inputs import resolve_inputs
from dataforge.depth import DepthEncoding, decode_rgb
from dataforge.images import decode_image
from dataforge.recipe import load_recipe

FACE_YAW_OFFSETS = {"left": math.pi / 2, "front": 0.0, "right": -math.pi / 2, "back": math.pi}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("samples")
    recipe = {
        "inputs": {"format": "synthetic", "synthetic": {"seed": 5, "episodes": 2}},
        "camera": {"width": 48, "height": 48},
        "panorama": {"face_size": 48},
        "images": {"codec": "png"},
        "depth": {"raw_mm": True},
        "output": {"dir": "out"},
    }
    (tmp / "recipe.yaml").write_text(yaml.safe_dump(recipe))
    recipe = load_recipe(tmp / "recipe.yaml")
    build(recipe, progress=False)
    rows = pads.dataset(tmp / "out" / "data" / "steps", format="parquet").to_table().to_pylist()
    info = json.loads((tmp / "out" / "meta" / "info.json").read_text())
    return recipe, rows, info


def raw_episode(recipe, episode_id: str):
    """The episode and its gt straight from the R2R-CE files, without dataforge's readers."""
    episodes_dir = resolve_inputs(recipe).episodes_path
    episodes = json.load(gzip.open(episodes_dir / "demo" / "demo.json.gz"))["episodes"]
    gt = json.load(gzip.open(episodes_dir / "demo" / "demo_gt.json.gz"))[episode_id]
    return next(e for e in episodes if str(e["episode_id"]) == episode_id), gt


def independent_poses(episode, gt):
    """(position, yaw) before every primitive: yaw from the start quaternion +/-15 degrees per turn, the
    position from the logged locations (one per forward step)."""
    x, y, z, w = episode["start_rotation"]
    yaw = 2 * math.atan2(y, w)
    locations = iter(gt["locations"])
    position = next(locations)
    poses = []
    for action in gt["actions"]:
        poses.append((np.array(position), yaw))
        if action == 1:
            position = next(locations)
        elif action in (2, 3):
            yaw += math.radians(15) * (1 if action == 2 else -1)
    return poses


def independent_merge(actions):
    """[(kind, count, first index)] runs of up to 3 equal primitives; stop alone."""
    kinds = {0: "stop", 1: "forward", 2: "left", 3: "right"}
    merged, i = [], 0
    while i < len(actions):
        j = i
        while j < len(actions) and actions[j] == actions[i] and j - i < 3 and actions[i] != 0:
            j += 1
        j = max(j, i + 1)
        merged.append((kinds[actions[i]], j - i, i))
        i = j
    return merged


def words(kind, count):
    return {"forward": f"move forward {25 * count} cm", "left": f"turn left {15 * count} degrees",
            "right": f"turn right {15 * count} degrees", "stop": "stop"}[kind]


def test_pose_and_labels_match_the_raw_files(built):
    recipe, rows, _ = built
    checked = 0
    for episode_id in {r["episode_id"] for r in rows}:
        episode, gt = raw_episode(recipe, episode_id)
        poses = independent_poses(episode, gt)
        merged = independent_merge(gt["actions"])
        mine = sorted((r for r in rows if r["episode_id"] == episode_id), key=lambda r: r["step"])
        assert len(mine) == len(merged)
        for row, (kind, count, start) in zip(mine, merged):
            position, yaw = poses[start]
            assert np.allclose(row["position"], position, atol=1e-6)
            assert abs(math.remainder(row["yaw"] - yaw, 2 * math.pi)) < 1e-9
            future = [words(k, c) for k, c, _ in merged[row["step"]:row["step"] + 3]]
            future += ["stop"] * (3 - len(future))
            assert row["actions_text"] == ", ".join(future)
            checked += 1
    assert checked == len(rows)


def test_faces_equal_a_fresh_render_of_the_same_pose(built):
    from dataforge.geometry import Camera, Pose, View, rotation_y
    from dataforge.render import create_renderer
    from dataforge.scenes import load_scene, resolve_scene_path

    recipe, rows, info = built
    row = rows[len(rows) // 2]
    scene = load_scene(resolve_scene_path(resolve_inputs(recipe).scenes_root, row["scene_id"]), up_axis="y")
    renderer = create_renderer("raycast", scene)
    eye = np.array(row["position"]) + [0.0, 1.25, 0.0]
    views = [View(eye, rotation_y(row["yaw"] + FACE_YAW_OFFSETS[name]), Camera(48, 48, 90.0))
             for name in ("left", "front", "right", "back")]
    rgb, depth = renderer.render(views)
    renderer.close()
    for face, expected in zip(row["pano_rgb"], rgb):
        assert np.array_equal(decode_image(face["bytes"]), expected)
    assert np.array_equal(decode_image(row["rgb"]["bytes"]), rgb[1])  # the mono camera is the front face
    encoding = DepthEncoding.from_dict(info["depth_encoding"])
    for face, mm, expected in zip(row["pano_depth"], row["pano_depth_mm"], depth):
        assert np.allclose(decode_image(mm["bytes"]) / 1000.0, expected, atol=0.0005 + 1e-6)
        decoded = decode_rgb(decode_image(face["bytes"]), encoding)
        solid = (expected > encoding.dmin) & (expected < encoding.dmax)
        log_step = np.log(encoding.dmax / encoding.dmin) / 255
        assert np.all(np.abs(np.log(decoded[solid] / expected[solid])) <= log_step)


def test_next_panorama_is_the_next_steps_panorama(built):
    _, rows, _ = built
    by_key = {(r["episode_id"], r["step"]): r for r in rows}
    for (episode_id, step), row in by_key.items():
        following = by_key.get((episode_id, step + 1), row)  # the stop step repeats its own
        assert row["next_pano_rgb"] == following["pano_rgb"]
        assert row["next_pano_depth"] == following["pano_depth"]
        assert [h["bytes"] for h in row["history"]] == [by_key[(episode_id, i)]["rgb"]["bytes"]
                                                        for i in row["history_steps"]]


def test_every_extra_column_a_recipe_can_name_is_declared_once():
    from dataforge.recipe import EXTRA_COLUMNS
    from dataforge.samples import EXTRA_FEATURES

    assert list(EXTRA_FEATURES) == list(EXTRA_COLUMNS)


def test_an_extra_value_that_does_not_fit_its_column_names_the_field():
    from dataforge.errors import InputError
    from dataforge.geometry import Pose
    from dataforge.samples import extra_values
    from dataforge.trajectories import Episode

    episode = Episode("e1", "e1", "s.glb", "train", "go", Pose([0, 0, 0], 0.0),
                      extra={"language": 5, "instruction_tokens": [1, 2]})
    assert extra_values(episode, ("instruction_tokens", "role")) == {"instruction_tokens": [1, 2], "role": None}
    with pytest.raises(InputError) as err:
        extra_values(episode, ("language",))
    assert err.value.field == "episode e1.extra.language" and "string" in err.value.message


def test_without_a_panorama_the_rows_have_no_panorama_columns(tmp_path):
    recipe = {"inputs": {"format": "synthetic", "synthetic": {"seed": 5, "episodes": 1}},
              "camera": {"width": 32, "height": 24, "hfov_deg": 79}, "panorama": {"enabled": False},
              "output": {"dir": "out"}}
    (tmp_path / "recipe.yaml").write_text(yaml.safe_dump(recipe))
    build(tmp_path / "recipe.yaml", progress=False)
    table = pads.dataset(tmp_path / "out" / "data" / "steps", format="parquet").to_table()
    assert not [c for c in table.column_names if "pano" in c]
    assert {p["task"] for p in table.column("prompts")[0].as_py()} == {"action"}
    assert decode_image(table.column("rgb")[0].as_py()["bytes"]).shape == (24, 32, 3)


def test_a_batch_of_poses_encodes_to_the_same_bytes_on_one_thread_or_many(monkeypatch):
    """The encoding threads (samples.encoding_pool) change when images are encoded, never their bytes or
    order: the rows of a build are the same for any thread count."""
    import os
    from concurrent.futures import ThreadPoolExecutor
    from pathlib import Path

    from dataforge import samples

    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml")
    rng = np.random.default_rng(3)
    rendered = [samples.RenderedPose(rng.integers(0, 256, (24, 32, 3), np.uint8),
                                     rng.integers(0, 256, (4, 16, 16, 3), np.uint8),
                                     rng.uniform(0.0, 8.0, (4, 16, 16)).astype(np.float32)) for _ in range(6)]

    def encoded_with(threads):
        monkeypatch.setattr(samples, "_pool", {"pid": os.getpid(), "pool": ThreadPoolExecutor(threads)})
        return samples.PoseEncoder(recipe, samples.Timings()).encode(rendered)

    one, many = encoded_with(1), encoded_with(4)
    assert [pose.rgb["bytes"] for pose in many] == [pose.rgb["bytes"] for pose in one]
    for images in ("pano_rgb", "pano_depth"):
        assert [[face["bytes"] for face in getattr(pose, images)] for pose in many] == \
               [[face["bytes"] for face in getattr(pose, images)] for pose in one]
    assert [decode_image(pose.rgb["bytes"]).shape for pose in many] == [(24, 32, 3)] * 6
