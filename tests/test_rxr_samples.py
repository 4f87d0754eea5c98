"""An RxR-CE style build, both roles at once, with looks: rows checked against the raw files and fresh renders.

The demo house's episodes are rewritten as RxR-CE files (VLN-CE's layout: val_seen/val_seen_{guide,follower}.json.gz
and their _gt), with LOOK_UP / LOOK_DOWN inserted into the guide episode's ground truth.
"""
import gzip
import json
import math

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pytest
import yaml

from dataforge.builder import build
from dataforge.description import DatasetDescription
from dataforge.geometry import Camera, Pose, sensor_view
from dataforge.images import decode_image
from dataforge.recipe import load_recipe
from dataforge.render import create_renderer
from dataforge.scenes import load_scene, resolve_scene_path

LOOK_UP, LOOK_DOWN = 4, 5
ALL_COLUMNS = ["role", "language", "instruction_id", "annotator_id", "edit_distance", "timed_instruction",
               "instruction_tokens", "geodesic_distance"]


def rxr_record(record, language, instruction_id):
    """An R2R-CE record with an RxR-CE instruction (VLN-CE's ExtendedInstructionData fields)."""
    text = record["instruction"]["instruction_text"]
    words = [{"word": word, "start_time": 0.4 * i, "end_time": 0.4 * i + 0.3} for i, word in enumerate(text.split())]
    return {**record, "instruction": {
        "instruction_id": instruction_id, "instruction_text": text, "language": language,
        "annotator_id": f"annotator-{instruction_id}", "edit_distance": 0.25, "timed_instruction": words,
        "instruction_tokens": text.lower().split()}}   # strings, as VLN-CE's RxR-CE episodes declare them


def with_looks(actions):
    """The actions with two LOOK_UPs after the 3rd primitive and a LOOK_DOWN before the last 3."""
    return actions[:3] + [LOOK_UP, LOOK_UP] + actions[3:-3] + [LOOK_DOWN] + actions[-3:]


def write_gz(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gzip.compress(json.dumps(obj).encode()))


@pytest.fixture(scope="module")
def rxr_build(tmp_path_factory, scene_demo, scene_demo_episodes):
    """(recipe, step rows, reasoning rows, raw {episode_id: (record, gt entry)}) of a 2-episode RxR-CE build."""
    scenes_root, _ = scene_demo
    records, gt = scene_demo_episodes
    guide, follower = sorted(records["episodes"], key=lambda r: len(gt[str(r["episode_id"])]["actions"]))[:2]
    guide_gt = {**gt[str(guide["episode_id"])]}
    guide_gt["actions"] = with_looks(guide_gt["actions"])
    raw = {str(guide["episode_id"]): (rxr_record(guide, "en-US", 101), guide_gt),
           str(follower["episode_id"]): (rxr_record(follower, "hi-IN", 202), gt[str(follower["episode_id"])])}
    tmp = tmp_path_factory.mktemp("rxr_build")
    for role, episode_id in (("guide", str(guide["episode_id"])), ("follower", str(follower["episode_id"]))):
        record, entry = raw[episode_id]
        write_gz(tmp / "rxr" / "val_seen" / f"val_seen_{role}.json.gz", {"episodes": [record]})
        write_gz(tmp / "rxr" / "val_seen" / f"val_seen_{role}_gt.json.gz", {episode_id: entry})
    recipe = {
        "inputs": {"format": "rxr_ce", "path": "rxr", "role": "*", "scenes_root": str(scenes_root), "up_axis": "y",
                   "extra_columns": ALL_COLUMNS},
        "actions": {"turn_step_deg": 15},  # the demo episodes turn 15 degrees; looks keep RxR-CE's 30
        # HFOV 90, so that a level frame is the panorama's front face; the sensor stays at RxR-CE's 0.88 m
        "camera": {"width": 48, "height": 48, "hfov_deg": 90}, "panorama": {"face_size": 48}, "history": {"frames": 2},
        "images": {"codec": "png"}, "output": {"dir": "out"},
    }
    (tmp / "recipe.yaml").write_text(yaml.safe_dump(recipe))
    recipe = load_recipe(tmp / "recipe.yaml")
    build(recipe, progress=False)
    rows = [pads.dataset(tmp / "out" / "data" / table, format="parquet").to_table().to_pylist()
            for table in ("steps", "reasoning")]
    return recipe, *rows, raw


@pytest.mark.slow
def test_rows_record_each_role_and_instruction_field(rxr_build):
    _, steps, reasoning, raw = rxr_build
    for rows in (steps, reasoning):
        assert {r["episode_id"] for r in rows} == set(raw)
        for row in rows:
            record, _ = raw[row["episode_id"]]
            instruction = record["instruction"]
            assert row["role"] == ("guide" if instruction["language"] == "en-US" else "follower")
            assert (row["language"], row["instruction_id"], row["annotator_id"], row["edit_distance"]) == (
                instruction["language"], str(instruction["instruction_id"]), instruction["annotator_id"], 0.25)
            assert row["timed_instruction"] == instruction["timed_instruction"]
            assert row["instruction_tokens"] == instruction["instruction_tokens"]
            assert row["geodesic_distance"] == pytest.approx(record["info"]["geodesic_distance"])
            assert row["instruction"] == instruction["instruction_text"]


@pytest.mark.slow
def test_the_description_declares_the_extra_columns_and_the_pitch_as_written(rxr_build):
    recipe, _, _, _ = rxr_build
    description = DatasetDescription.read(recipe.output.dir)
    for table in ("steps", "reasoning"):
        schema = pads.dataset(recipe.output.dir / "data" / table, format="parquet").schema
        features = description.tables[table].features
        assert set(features) == set(schema.names)
        assert set(ALL_COLUMNS) <= set(features)
        assert schema.field("instruction_tokens").type == pa.list_(pa.string())   # VLN-CE's List[str]
    assert description.tables["steps"].features["pitch"].dtype == "double"
    assert "pitch" not in description.tables["reasoning"].features


@pytest.mark.slow
def test_looks_are_labelled_and_pitch_the_monocular_frame(rxr_build, scene_demo):
    recipe, steps, _, raw = rxr_build
    guide_id = next(i for i, (r, _) in raw.items() if r["instruction"]["language"] == "en-US")
    rows = sorted((r for r in steps if r["episode_id"] == guide_id), key=lambda r: r["step"])
    texts = [row["actions"][0]["text"] for row in rows]
    up = texts.index("look up 60 degrees")  # the two LOOK_UPs, merged as turns are
    down = texts.index("look down 30 degrees")
    pitches = [round(math.degrees(row["pitch"]), 9) for row in rows]
    assert pitches == [0.0] * (up + 1) + [60.0] * (down - up) + [30.0] * (len(rows) - down - 1)
    assert [row["actions"][0]["unit"] for row in (rows[up], rows[down])] == ["degrees", "degrees"]
    # a pitched frame is a fresh render of the pitched camera; the panorama stays level, so a level frame is
    # its front face, and the look itself moves nothing
    scene = load_scene(resolve_scene_path(scene_demo[0], rows[0]["scene_id"]), up_axis="y")
    renderer = create_renderer("raycast", scene)
    for row in (rows[up], rows[up + 1], rows[down + 1]):
        pose = Pose(row["position"], row["yaw"], row["pitch"])
        (expected,), _ = renderer.render([sensor_view(pose, Camera(48, 48, 90.0), 0.88)])
        frame = decode_image(row["rgb"]["bytes"])
        assert np.array_equal(frame, expected) and (row["pitch"] == 0.0) == (row["rgb"] == row["pano_rgb"][1])
    renderer.close()
    assert rows[up + 1]["position"] == rows[up]["position"] and rows[up + 1]["pano_rgb"] == rows[up]["pano_rgb"]
    follower = [r for r in steps if r["episode_id"] != guide_id]
    assert {r["pitch"] for r in follower} == {0.0}


def test_a_mounted_camera_pitch_tilts_every_frame(tmp_path, scene_demo):
    scenes_root, episodes_dir = scene_demo
    recipe = {"inputs": {"format": "r2r_ce", "path": str(episodes_dir), "split": "demo", "limit": 1,
                         "scenes_root": str(scenes_root), "up_axis": "y"},
              "camera": {"width": 16, "height": 12, "hfov_deg": 79, "pitch_deg": -30},
              "panorama": {"enabled": False}, "history": {"frames": 0}, "images": {"codec": "png"},
              "tasks": ["action"], "output": {"dir": "out"}}
    (tmp_path / "recipe.yaml").write_text(yaml.safe_dump(recipe))
    build(tmp_path / "recipe.yaml", progress=False)
    rows = pads.dataset(tmp_path / "out" / "data" / "steps", format="parquet").to_table().to_pylist()
    assert "pitch" not in rows[0]  # no looks in R2R-CE: the pitch is the recipe's, the same for every row
    scene = load_scene(resolve_scene_path(scenes_root, rows[0]["scene_id"]), up_axis="y")
    renderer = create_renderer("raycast", scene)
    for row in rows[::5]:
        view = sensor_view(Pose(row["position"], row["yaw"]), Camera(16, 12, 79.0), 1.25, math.radians(-30))
        (expected,), _ = renderer.render([view])
        assert np.array_equal(decode_image(row["rgb"]["bytes"]), expected)
    renderer.close()


def test_a_minimal_rxr_ce_recipe_renders_with_vln_ces_rxr_camera_and_inspect_names_what_the_format_filled_in(
        tmp_path, scene_demo, scene_demo_episodes):
    from dataforge.inspect_dataset import format_report, inspect_dataset

    scenes_root, _ = scene_demo
    records, gt = scene_demo_episodes
    shortest = min(records["episodes"], key=lambda r: len(gt[str(r["episode_id"])]["actions"]))
    episode_id = str(shortest["episode_id"])
    write_gz(tmp_path / "rxr" / "val_seen" / "val_seen_guide.json.gz", {"episodes": [rxr_record(shortest, "en-US", 7)]})
    write_gz(tmp_path / "rxr" / "val_seen" / "val_seen_guide_gt.json.gz", {episode_id: gt[episode_id]})
    (tmp_path / "recipe.yaml").write_text(yaml.safe_dump({
        "inputs": {"format": "rxr_ce", "path": "rxr", "scenes_root": str(scenes_root), "up_axis": "y"},
        "actions": {"turn_step_deg": 15},  # the demo episodes turn 15 degrees
        "panorama": {"enabled": False}, "history": {"frames": 0}, "tasks": ["action"], "output": {"dir": "out"}}))
    build(tmp_path / "recipe.yaml", progress=False)
    row = pads.dataset(tmp_path / "out" / "data" / "steps", format="parquet").head(1).to_pylist()[0]
    assert decode_image(row["rgb"]["bytes"]).shape == (480, 640, 3)
    report = inspect_dataset(tmp_path / "out")
    camera = {key: report["format_defaults"][f"camera.{key}"] for key in ("width", "height", "hfov_deg",
                                                                             "sensor_height_m")}
    assert camera == {"width": 640, "height": 480, "hfov_deg": 79.0, "sensor_height_m": 0.88}
    assert (report["format_defaults"]["depth.dmin"], report["format_defaults"]["depth.dmax"]) == (0.5, 5.0)
    assert report["format_defaults"]["actions.tilt_step_deg"] == 30.0
    assert "actions.turn_step_deg" not in report["format_defaults"]   # the recipe gave it
    text = format_report(report)
    assert "filled in by the defaults of inputs.format rxr_ce:" in text and "  camera.width: 640" in text
