"""recipes/streamvln.yaml, navila.yaml, internnav.yaml: each trainer's sensor, a tiny build of each exported to
its trainer's format, and the one warning line `dataforge export` prints when a build's camera or granularity
is not what that trainer was trained on."""
import dataclasses
from pathlib import Path

import pytest

from build_helpers import run_cli
from dataforge.builder import build
from dataforge.description import DatasetDescription
from dataforge.exports import trainer_mismatch
from dataforge.recipe import load_recipe
from tests.build_helpers import demo_cache  # noqa: F401 - autouse fixture

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
TINY = {"inputs": {"format": "synthetic", "limit": 1, "synthetic": {"episodes": 2}}, "camera.width": 32,
        "camera.height": 24}
# (recipe, export format, width, height, hfov): the trainers' own configs, named in each recipe's header
PRESETS = [("streamvln", "streamvln", 640, 480, 79.0), ("navila", "navila", 512, 512, 90.0),
           ("internnav", "internnav", 640, 480, 79.0)]


@pytest.mark.parametrize("name, fmt, width, height, hfov", PRESETS)
def test_each_trainer_preset_has_its_sensor_and_builds_tiny_for_its_export(name, fmt, width, height, hfov,
                                                                           tmp_path, capsys):
    recipe = load_recipe(RECIPES / f"{name}.yaml")
    camera = recipe.camera
    assert (camera.width, camera.height, camera.hfov_deg, camera.sensor_height_m) == (width, height, hfov, 1.25)
    assert (recipe.actions.forward_step_m, recipe.actions.turn_step_deg) == (0.25, 15.0)
    assert recipe.writes_frames_table and recipe.inputs.format == "r2r_ce"

    build(recipe.with_overrides(out=tmp_path / "build", overrides=TINY), progress=False)
    code, err, out = run_cli(capsys, "-q", "export", tmp_path / "build", "--to", fmt, tmp_path / "export")
    assert code == 0 and out
    # shrunk to 32x24 for the test: the one warning says so, naming the trainer's sensor and the preset
    assert err == [f"dataforge: warning: dataset {name!r}: its camera is 32x24 HFOV {hfov:g}, "
                   f"{_trainer(fmt)} trained on {width}x{height} "
                   f"HFOV {hfov:g} ({_source(fmt)}; recipe recipes/{name}.yaml has that sensor)"]
    # at the preset's own camera there is nothing to say
    description = DatasetDescription.read(tmp_path / "build")
    full = dataclasses.replace(description, recipe={**description.recipe, "camera": recipe.to_dict()["camera"]})
    assert _trained_on(fmt).mismatch(full) is None


def test_a_build_of_merged_steps_only_is_told_the_trainer_used_every_primitive(eco_cubemap, tmp_path, capsys):
    code, err, _ = run_cli(capsys, "-q", "export", eco_cubemap, "--to", "navila", tmp_path / "navila")
    assert code == 0 and len(err) == 1
    assert err[0].startswith("dataforge: warning: dataset 'demo': its camera is 48x36 HFOV 90, NaVILA trained "
                             "on 512x512 HFOV 90; it has a frame per merged step, NaVILA trained on a frame "
                             "after every primitive action (output.frames_table: true)")
    assert trainer_mismatch(eco_cubemap, "lerobot") is None  # LeRobot is no one trainer: nothing to compare
    code, err, _ = run_cli(capsys, "-q", "export", eco_cubemap, "--to", "lerobot", tmp_path / "lerobot")
    assert code == 0 and err == []


def test_an_rxr_ce_camera_height_and_turn_are_told_though_its_resolution_is_the_trainer_s(tmp_path, capsys):
    # RxR-CE's camera is StreamVLN's 640x480 HFOV 79, but 0.88 m high, and its turns are 30 degrees
    rxr = {**TINY, "camera.sensor_height_m": 0.88, "actions.turn_step_deg": 30}
    build(load_recipe(RECIPES / "streamvln.yaml").with_overrides(out=tmp_path / "build", overrides=rxr),
          progress=False)
    code, err, _ = run_cli(capsys, "-q", "export", tmp_path / "build", "--to", "streamvln", tmp_path / "export")
    assert code == 0
    assert err == ["dataforge: warning: dataset 'streamvln': its camera is 32x24 HFOV 79, StreamVLN trained on "
                   "640x480 HFOV 79; its camera is 0.88 m high, StreamVLN trained at 1.25 m; its primitives are "
                   "25 cm / 30 degrees, StreamVLN trained on 25 cm / 15 degrees (StreamVLN 0796d50 "
                   "config/vln_r2r.yaml; recipe recipes/streamvln.yaml has that sensor)"]
    description = DatasetDescription.read(tmp_path / "build")
    camera = {**description.recipe["camera"], "width": 640, "height": 480}
    at_rxr_resolution = dataclasses.replace(description, recipe={**description.recipe, "camera": camera})
    assert trainer_mismatch(tmp_path / "build", "internnav").startswith("dataset 'streamvln': its camera is 32x24")
    assert _trained_on("streamvln").mismatch(at_rxr_resolution).startswith(
        "dataset 'streamvln': its camera is 0.88 m high, StreamVLN trained at 1.25 m; its primitives are 25 cm / 30")


def _trained_on(fmt):
    import importlib

    return importlib.import_module(f"dataforge.exports.{fmt}").TRAINED_ON


def _trainer(fmt):
    return {"streamvln": "StreamVLN", "navila": "NaVILA", "internnav": "InternNav"}[fmt]


def _source(fmt):
    return _trained_on(fmt).source
