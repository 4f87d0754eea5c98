"""Recipes: defaults, round trips, hashing, overrides and one precise message per mistake."""
from __future__ import annotations

import ast
import json
import math
import pickle
import re
from pathlib import Path

import pytest

from dataforge.errors import InputError
from dataforge.recipe import (RXR_LANGUAGES, TASKS, RecipeError, apply_overrides, load_recipe,
                              parse_size, recipe_from_dict, recipe_hash, schema_paths)

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
SYNTH = "inputs: {format: synthetic}\n"


def write(tmp_path: Path, text: str, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def problems(tmp_path: Path, text: str) -> RecipeError:
    with pytest.raises(RecipeError) as info:
        load_recipe(write(tmp_path, text))
    return info.value


def reversed_keys(value):
    """The same data with every mapping's keys in reverse order."""
    if isinstance(value, dict):
        return {k: reversed_keys(value[k]) for k in reversed(list(value))}
    return [reversed_keys(v) for v in value] if isinstance(value, list) else value


# ---------------------------------------------------------------- defaults

def test_minimal_recipe_gets_the_method_defaults(tmp_path):
    recipe = load_recipe(write(tmp_path, SYNTH, "mini.yaml"))
    assert recipe.name == "mini"
    assert recipe.source == str(tmp_path / "mini.yaml")
    assert recipe.inputs.split == "demo" and recipe.inputs.up_axis == "y"
    assert recipe.inputs.synthetic.seed == 0 and recipe.inputs.synthetic.episodes == 24
    assert recipe.inputs.role is None and recipe.inputs.languages is None and recipe.inputs.extra_columns == ()
    assert (recipe.actions.forward_step_m, recipe.actions.turn_step_deg, recipe.actions.max_merge) == (0.25, 15.0, 3)
    assert recipe.actions.tilt_step_deg is None  # no looks outside RxR-CE
    assert dict(recipe.actions.wording) == {"forward": "move forward {amount} cm", "left": "turn left {amount} degrees",
                                            "right": "turn right {amount} degrees",
                                            "look_up": "look up {amount} degrees",
                                            "look_down": "look down {amount} degrees", "stop": "stop"}
    assert recipe.renderer.name == "raycast" and recipe.renderer.settings == {}
    assert recipe.camera.pinhole().focal == pytest.approx(112.0)  # 224 px at 90 degrees HFOV
    assert recipe.camera.sensor_height_m == 1.25 and recipe.camera.pitch_deg == 0.0
    assert recipe.recovery.agent.slide is True
    assert (recipe.history.frames, recipe.history.policy, recipe.history.storage) == (8, "pad", "embed")
    assert recipe.future_actions == 3
    assert (recipe.panorama.format, recipe.panorama.face_size, recipe.panorama.equirect_height) == ("cubemap", 224, 704)
    assert (recipe.depth.encoding, recipe.depth.dmin, recipe.depth.dmax, recipe.depth.colormap) == ("log", 0.1, 10.0,
                                                                                                    "turbo")
    assert (recipe.images.codec, recipe.images.quality, recipe.images.depth_codec) == ("jpeg", 90, "png")
    assert recipe.tasks == TASKS and recipe.prompts.with_instruction == "both"
    assert recipe.output.dir == tmp_path / "build" / "mini"
    assert (recipe.output.shard_bytes, recipe.output.row_group_bytes) == (256_000_000, 4_000_000)
    assert (recipe.workers, recipe.executor, recipe.on_error, recipe.progress) == ("auto", "local", "stop", True)


def test_demo_recipe_lists_exactly_the_defaults():
    demo = load_recipe(RECIPES / "demo.yaml")
    minimal = recipe_from_dict({"inputs": {"format": "synthetic"}, "output": {"dir": "../build/demo"}}, RECIPES,
                               source="demo.yaml")
    assert demo == minimal
    assert demo.output.dir == RECIPES.parent / "build" / "demo"


def test_format_dependent_defaults(tmp_path):
    r2r = recipe_from_dict({"inputs": {"format": "r2r_ce", "path": "eps"}}, tmp_path)
    rxr = recipe_from_dict({"inputs": {"format": "rxr_ce", "path": "eps"}}, tmp_path)
    jsonl = recipe_from_dict({"inputs": {"format": "jsonl", "path": "eps.jsonl"}}, tmp_path)
    z_up_house = recipe_from_dict({"inputs": {"format": "synthetic", "synthetic": {"up_axis": "z"}}}, tmp_path)
    assert (r2r.inputs.up_axis, r2r.inputs.split, r2r.inputs.role) == ("z", "val_seen", None)
    assert r2r.inputs.synthetic is None
    assert (rxr.inputs.up_axis, rxr.inputs.role, rxr.inputs.languages) == ("z", "guide", RXR_LANGUAGES)
    # VLN-CE rxr_vlnce_english_task.yaml: TURN_ANGLE 30, TILT_ANGLE 30, ALLOW_SLIDING False, RADIUS 0.18
    assert (rxr.actions.turn_step_deg, rxr.actions.tilt_step_deg, rxr.recovery.agent.slide) == (30.0, 30.0, False)
    assert rxr.inputs.extra_columns == ("role", "language", "instruction_id", "annotator_id", "edit_distance")
    assert (r2r.actions.tilt_step_deg, r2r.recovery.agent.slide, r2r.inputs.extra_columns) == (None, True, ())
    assert jsonl.inputs.up_axis == "y"
    assert z_up_house.inputs.up_axis == "z"  # the loader follows the axis the house is generated with
    assert r2r.name == "recipe"  # no file name to take the stem of


def test_paths_resolve_against_the_recipe_folder_and_expand_home(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    recipe = load_recipe(write(tmp_path, "inputs: {format: r2r_ce, path: ../data/eps, scenes_root: ~/scenes}\n"
                                         "output: {dir: out}\n", "r.yaml"))
    assert recipe.inputs.path == tmp_path.parent / "data" / "eps"
    assert recipe.inputs.scenes_root == tmp_path / "home" / "scenes"
    assert recipe.output.dir == tmp_path / "out"


def test_lists_are_canonical_and_yaml_exponents_are_numbers(tmp_path):
    recipe = load_recipe(write(tmp_path, "inputs: {format: rxr_ce, path: x, languages: [te-IN, en-US]}\n"
                                         "tasks: [instruction_reasoning, action]\ndepth: {dmin: 5e-2}\n"))
    assert recipe.inputs.languages == ("en-US", "te-IN")
    assert recipe.tasks == ("action", "instruction_reasoning")
    assert recipe.depth.dmin == 0.05


def test_without_panorama_the_default_tasks_need_none():
    recipe = recipe_from_dict({"inputs": {"format": "synthetic"}, "panorama": {"enabled": False}}, ".")
    assert recipe.tasks == ("action", "instruction_reasoning")


@pytest.mark.parametrize("given, role, languages", [
    ({"role": "*"}, ("guide", "follower"), RXR_LANGUAGES),
    ({"role": ["*"], "languages": ["*"]}, ("guide", "follower"), RXR_LANGUAGES),
    ({"role": ["follower", "*"], "languages": "*"}, ("guide", "follower"), RXR_LANGUAGES),
    ({"role": ["follower"], "languages": ["hi-IN", "*"]}, ("follower",), RXR_LANGUAGES),
])
def test_vln_ces_wildcard_stands_for_every_role_and_every_language(given, role, languages):
    """VLN-CE's DATASET.ROLES and LANGUAGES take "*" (alone or in the list) for all of them
    (habitat_extensions/task.py: ALL_ROLES_MASK, ALL_LANGUAGES_MASK); the recipe holds what it stands for."""
    recipe = recipe_from_dict({"inputs": {"format": "rxr_ce", "path": "x", **given}}, ".")
    assert (recipe.inputs.role, recipe.inputs.languages) == (role, languages)
    spelled_out = recipe_from_dict({"inputs": {"format": "rxr_ce", "path": "x", "role": list(role),
                                               "languages": list(languages)}}, ".")
    assert recipe_hash(recipe) == recipe_hash(spelled_out)


def test_shipped_recipes_match_their_benchmarks_and_document_every_key():
    r2r, rxr = load_recipe(RECIPES / "r2r_ce.yaml"), load_recipe(RECIPES / "rxr_ce.yaml")
    camera = r2r.camera
    assert (camera.sensor_height_m, camera.width, camera.height, camera.hfov_deg) == (1.25, 224, 224, 90)
    assert r2r.actions.turn_step_deg == 15 and r2r.inputs.up_axis == "z"
    camera = rxr.camera
    assert (camera.sensor_height_m, camera.width, camera.height, camera.hfov_deg) == (0.88, 640, 480, 79)
    assert rxr.actions.turn_step_deg == 30 and rxr.inputs.role == "guide"
    assert (rxr.actions.tilt_step_deg, rxr.recovery.agent.radius_m, rxr.recovery.agent.slide) == (30, 0.18, False)
    assert (r2r.recovery.agent.radius_m, r2r.recovery.agent.height_m, r2r.recovery.agent.slide) == (0.1, 1.5, True)
    assert r2r.inputs.scenes_root == RECIPES.parent / "data" / "scene_datasets"
    for name, skip in (("demo", "-"), ("r2r_ce", "inputs.synthetic."), ("rxr_ce", "inputs.synthetic.")):
        text = (RECIPES / f"{name}.yaml").read_text()
        keys = {path.rsplit(".", 1)[-1] for path in schema_paths() if not path.startswith(skip)}
        assert [key for key in sorted(keys) if f"{key}:" not in text and f"{key} /" not in text] == [], name


# ---------------------------------------------------------------- round trips and the hash

EVERY_SECTION_CHANGED = {
    "name": "ablation-1",
    "inputs": {"format": "rxr_ce", "path": "/data/rxr", "split": "val_unseen", "role": ["follower", "guide"],
               "languages": ["hi-IN"], "scenes_root": "/data/scenes", "up_axis": "y", "limit": 5,
               "episode_ids": [3, "abc"], "extra_columns": ["timed_instruction", "language"]},
    "actions": {"forward_step_m": 0.5, "turn_step_deg": 30, "tilt_step_deg": 15, "max_merge": 2,
                "wording": {"forward": "go {amount} cm", "left": "left {amount:>4}", "right": "right {amount}",
                            "look_up": "up {amount}", "look_down": "down {amount}", "stop": "halt"}},
    "renderer": {"name": "pybullet", "settings": {"shadows": False, "tiles": [2, 2], "light": {"dir": [0, 1, 0]}}},
    "camera": {"hfov_deg": 79, "width": 640, "height": 480, "sensor_height_m": 0.88, "pitch_deg": -30},
    "history": {"frames": 0, "policy": "repeat", "storage": "reference"},
    "future_actions": 5,
    "panorama": {"enabled": True, "format": "equirect", "face_size": 128, "equirect_height": 512},
    "depth": {"encoding": "inverse", "dmin": 0.5, "dmax": 20, "colormap": "gray", "raw_mm": True},
    "images": {"codec": "webp", "quality": 75, "depth_codec": "png"},
    "tasks": ["action", "pano_depth"],
    "prompts": {"with_instruction": "without"},
    "output": {"dir": "/tmp/out", "shard_bytes": "1GiB", "row_group_bytes": 1000},
    "workers": 2, "executor": "ray", "on_error": "skip", "progress": False,
}


@pytest.mark.parametrize("data", [{"inputs": {"format": "synthetic"}}, EVERY_SECTION_CHANGED,
                                  {"inputs": {"format": "pkg.readers:episodes", "path": "x"}}],
                         ids=["defaults", "every-section-changed", "custom-reader"])
def test_every_section_round_trips_through_to_dict(tmp_path, data):
    recipe = recipe_from_dict(data, tmp_path)
    plain = json.loads(json.dumps(recipe.to_dict()))  # JSON-able
    again = recipe_from_dict(plain, tmp_path / "elsewhere")
    assert again == recipe
    for section in plain:
        assert getattr(again, section) == getattr(recipe, section)
    assert again.to_dict() == plain
    assert pickle.loads(pickle.dumps(recipe)) == recipe  # worker processes receive the recipe pickled


def test_every_section_changed_reads_as_written(tmp_path):
    recipe = recipe_from_dict(EVERY_SECTION_CHANGED, tmp_path)
    assert recipe.inputs.episode_ids == (3, "abc")
    assert recipe.inputs.role == ("follower", "guide")  # read in the order given, as VLN-CE's ROLES
    assert recipe.inputs.extra_columns == ("language", "timed_instruction")
    assert recipe.output.shard_bytes == 2**30
    assert recipe.depth.dmax == 20.0 and isinstance(recipe.depth.dmax, float)
    assert recipe.renderer.settings["light"] == {"dir": [0, 1, 0]}


def test_hash_ignores_key_order_and_run_settings_but_not_content(tmp_path):
    base = recipe_hash(recipe_from_dict(EVERY_SECTION_CHANGED, tmp_path))
    assert len(base) == 64
    assert recipe_hash(recipe_from_dict(reversed_keys(EVERY_SECTION_CHANGED), tmp_path)) == base
    run_only = {"output.dir": "/elsewhere", "workers": 7, "executor": "local", "progress": True}
    assert recipe_hash(recipe_from_dict(apply_overrides(EVERY_SECTION_CHANGED, run_only), tmp_path)) == base
    for key, value in {"depth.encoding": "log", "camera.width": 320, "camera.pitch_deg": 0, "inputs.role": "*",
                       "actions.tilt_step_deg": 30, "inputs.extra_columns": [], "inputs.limit": None, "name": "other",
                       "output.shard_bytes": "2GiB", "on_error": "stop", "renderer.settings.shadows": True}.items():
        changed = recipe_from_dict(apply_overrides(EVERY_SECTION_CHANGED, {key: value}), tmp_path)
        assert recipe_hash(changed) != base, key


def test_int_and_float_spellings_hash_alike(tmp_path):
    as_int = recipe_from_dict({"inputs": {"format": "synthetic"}, "camera": {"hfov_deg": 90}}, tmp_path)
    as_float = recipe_from_dict({"inputs": {"format": "synthetic"}, "camera": {"hfov_deg": 90.0}}, tmp_path)
    assert recipe_hash(as_int) == recipe_hash(as_float)


# ---------------------------------------------------------------- one precise message per mistake

BAD_RECIPES = [
    # (recipe text, the one problem's path, a fragment of its message)
    (SYNTH + "depht: {dmin: 0.2}\n", "depht", "did you mean 'depth'?"),
    (SYNTH + "depth: {dmni: 0.2}\n", "depth.dmni", "did you mean 'dmin'?"),
    (SYNTH + "dmin: 0.2\n", "dmin", "did you mean 'depth.dmin'?"),
    (SYNTH + "camera: {widht: 320}\n", "camera.widht", "did you mean 'width'?"),
    (SYNTH + "camera: {width: '224'}\n", "camera.width", "expected an integer or null, got '224'"),
    (SYNTH + "camera: {width: 224.5}\n", "camera.width", "expected an integer or null, got 224.5"),
    (SYNTH + "history: {frames: true}\n", "history.frames", "expected an integer, got true"),
    (SYNTH + "camera: {hfov_deg: yes}\n", "camera.hfov_deg", "expected a number or null, got true"),
    (SYNTH + "history: {frames: null}\n", "history.frames", "expected an integer, got null"),
    (SYNTH + "panorama: {format: equirectangular}\n", "panorama.format", "did you mean 'equirect'?"),
    (SYNTH + "depth: {encoding: logarithmic}\n", "depth.encoding", "one of 'linear', 'inverse', 'log'"),
    (SYNTH + "executor: slurm\n", "executor", "expected one of 'local', 'ray', got 'slurm'"),
    ("inputs: {format: r2r, path: x}\n", "inputs.format", "did you mean 'r2r_ce'?"),
    ("inputs: {format: 'my module:read', path: x}\n", "inputs.format", "a custom reader 'package.module:function'"),
    (SYNTH + "depth: {dmin: 5, dmax: 5}\n", "depth.dmin", "must be less than dmax (5.0), got 5.0"),
    (SYNTH + "depth: {dmin: 12}\n", "depth.dmin", "must be less than dmax (10.0)"),
    (SYNTH + "depth: {dmin: 0}\n", "depth.dmin", "must be > 0, got 0"),
    (SYNTH + "depth: {dmax: .nan}\n", "depth.dmax", "must be a finite number"),
    (SYNTH + "camera: {hfov_deg: 0}\n", "camera.hfov_deg", "must be > 0 and < 180, got 0"),
    (SYNTH + "camera: {hfov_deg: 180}\n", "camera.hfov_deg", "must be > 0 and < 180, got 180"),
    (SYNTH + "camera: {height: -224}\n", "camera.height", "must be >= 8 and <= 4096, got -224"),
    (SYNTH + "panorama: {face_size: 0}\n", "panorama.face_size", "must be >= 8 and <= 4096, got 0"),
    (SYNTH + "images: {quality: 101}\n", "images.quality", "must be >= 1 and <= 100, got 101"),
    (SYNTH + "actions: {turn_step_deg: 181}\n", "actions.turn_step_deg", "must be > 0 and <= 180"),
    (SYNTH + "actions: {max_merge: 0}\n", "actions.max_merge", "must be >= 1 and <= 100, got 0"),
    (SYNTH + "future_actions: 0\n", "future_actions", "must be >= 1 and <= 100, got 0"),
    (SYNTH + "output: {shard_bytes: 256 MBs}\n", "output.shard_bytes", "cannot read '256 MBs' as a size"),
    (SYNTH + "output: {shard_bytes: -1GB}\n", "output.shard_bytes", "cannot read '-1GB' as a size"),
    (SYNTH + "output: {row_group_bytes: 0}\n", "output.row_group_bytes", "must be > 0 and <= 10000000000, got 0"),
    ("inputs: {format: rxr_ce, path: x, languages: [en-US, en-GB]}\n", "inputs.languages[1]",
     "expected one of 'en-US', 'en-IN', 'hi-IN', 'te-IN', '*', got 'en-GB'"),
    ("inputs: {format: rxr_ce, path: x, languages: [hi-IN, hi-IN]}\n", "inputs.languages[1]", "listed twice"),
    ("inputs: {format: rxr_ce, path: x, languages: en-US}\n", "inputs.languages", "expected one of '*', got 'en-US'"),
    ("inputs: {format: r2r_ce, path: x, role: guide}\n", "inputs.role",
     "only valid with inputs.format 'rxr_ce', not 'r2r_ce'"),
    ("inputs: {format: r2r_ce, path: x, languages: [en-US]}\n", "inputs.languages", "only valid with"),
    ("inputs: {format: rxr_ce, path: x, role: all}\n", "inputs.role", "expected one of 'guide', 'follower', '*'"),
    ("inputs: {format: rxr_ce, path: x, role: [guide, leader]}\n", "inputs.role[1]",
     "expected one of 'guide', 'follower', '*', got 'leader'"),
    ("inputs: {format: rxr_ce, path: x, role: [guide, guide]}\n", "inputs.role[1]", "listed twice"),
    ("inputs: {format: r2r_ce, path: x, extra_columns: [language]}\n", "inputs.extra_columns[0]",
     "r2r_ce episodes have no language; they have instruction_tokens, geodesic_distance, scene_id_as_written"),
    ("inputs: {format: rxr_ce, path: x, extra_columns: [langauge]}\n", "inputs.extra_columns[0]",
     "did you mean 'language'?"),
    ("inputs: {format: r2r_ce, path: x}\nactions: {tilt_step_deg: 30}\n", "actions.tilt_step_deg",
     "r2r_ce episodes have no LOOK_UP / LOOK_DOWN"),
    ("inputs: {format: rxr_ce, path: x}\nactions: {tilt_step_deg: 120}\n", "actions.tilt_step_deg",
     "must be > 0 and <= 90"),
    (SYNTH + "camera: {pitch_deg: 95}\n", "camera.pitch_deg", "must be >= -90 and <= 90, got 95"),
    (SYNTH + "actions: {wording: {look_up: look up}}\n", "actions.wording.look_up", "must contain {amount}"),
    ("inputs: {format: jsonl, path: x, synthetic: {seed: 1}}\n", "inputs.synthetic",
     "only valid with inputs.format 'synthetic'"),
    ("inputs: {path: x}\n", "inputs.format", "required key is missing"),
    ("camera: {width: 320}\n", "inputs.format", "required key is missing"),
    ("inputs: {format: r2r_ce}\n", "inputs.path", "required key is missing (needed with inputs.format 'r2r_ce')"),
    (SYNTH + "camera: [224, 224]\n", "camera", "expected a mapping, got a list"),
    ("inputs: {format: synthetic, synthetic: [1]}\n", "inputs.synthetic", "expected a mapping or null, got a list"),
    (SYNTH + "actions: {wording: {left: turn left}}\n", "actions.wording.left", "must contain {amount}"),
    (SYNTH + "actions: {wording: {forward: 'go {amount} {unit}'}}\n", "actions.wording.forward",
     "placeholder {unit} is not filled in"),
    (SYNTH + "actions: {wording: {stop: 'stop after {amount}'}}\n", "actions.wording.stop", "takes no placeholders"),
    (SYNTH + "actions: {wording: {right: 'turn {amount'}}\n", "actions.wording.right", "not a valid template"),
    (SYNTH + "tasks: [action, pano_rbg]\n", "tasks[1]", "did you mean 'pano_rgb'?"),
    (SYNTH + "tasks: []\n", "tasks", "must list at least 1 item"),
    (SYNTH + "panorama: {enabled: false}\ntasks: [action, pano_rgb]\n", "tasks[1]", "needs panorama.enabled: true"),
    (SYNTH + "inputs: {format: synthetic, limit: 0}\n", "line 2, column 1", "duplicate key 'inputs'"),
    ("inputs: {format: synthetic, limit: 0}\n", "inputs.limit", "must be >= 1, got 0"),
    ("inputs: {format: jsonl, path: x, episode_ids: [1, [2]]}\n", "inputs.episode_ids[1]",
     "expected an integer or a string, got a list"),
    (SYNTH + "name: my/dataset\n", "name", "must be a plain name"),
    (SYNTH + "renderer: {settings: {1: fast}}\n", "renderer.settings.1", "keys must be strings"),
    (SYNTH + "renderer: {settings: {when: 2024-01-01}}\n", "renderer.settings.when", "expected a plain value"),
    (SYNTH + "camera: {width: 224\n", "line 3, column 1", "invalid YAML"),
    (SYNTH + "camera:\n  width: 1\n   height: 2\n", "line 4, column 10", "invalid YAML"),
    ("- inputs: {format: synthetic}\n", "", "expected a mapping of recipe sections at the top level, got a list"),
    ("# nothing yet\n", "", "the recipe is empty"),
]


@pytest.mark.parametrize("text, path, fragment", BAD_RECIPES, ids=[f"{p or 'file'}-{i}" for i, (_, p, _) in
                                                                   enumerate(BAD_RECIPES)])
def test_bad_recipe_names_the_exact_path(tmp_path, text, path, fragment):
    err = problems(tmp_path, text)
    assert [p.path for p in err.problems] == [path], str(err)
    assert fragment in err.problems[0].message
    prefix = f"{tmp_path / 'bad.yaml'}: {path}: " if path else f"{tmp_path / 'bad.yaml'}: "
    assert str(err) == prefix + err.problems[0].message


def test_every_problem_is_reported_at_once(tmp_path):
    err = problems(tmp_path, "inputs: {format: r2r_ce, role: guide}\n"
                             "camera: {hfov_deg: 180, width: wide}\n"
                             "depth: {dmin: 3, dmax: 2, colour: jet}\n"
                             "history: [8]\nworkers: 0\n")
    assert sorted(p.path for p in err.problems) == sorted([
        "inputs.path", "inputs.role", "camera.hfov_deg", "camera.width", "depth.colour", "depth.dmin", "history",
        "workers"])
    lines = str(err).splitlines()
    assert len(lines) == 8 and all(line.startswith(f"{tmp_path / 'bad.yaml'}: ") for line in lines)
    assert "depth.colour: unknown key; did you mean 'colormap'?" in str(err)


def test_recipe_error_is_an_input_error_that_pickles(tmp_path):
    err = problems(tmp_path, "camera: {width: 1}\n")
    assert isinstance(err, InputError)
    assert (err.file, err.field) == (str(tmp_path / "bad.yaml"), "inputs.format")
    assert str(pickle.loads(pickle.dumps(err))) == str(err)


def test_missing_file_is_a_recipe_error(tmp_path):
    with pytest.raises(RecipeError, match="cannot read the recipe"):
        load_recipe(tmp_path / "nope.yaml")


def test_equirect_height_follows_the_face_size_unless_given(tmp_path):
    """pi / height radians per equirect pixel is never coarser than a face's finest, 1 / face_size at its edge
    midpoints; the height is capped at the largest image edge a recipe allows."""
    sized = load_recipe(write(tmp_path, SYNTH + "panorama: {face_size: 100}\n", "sized.yaml"))
    assert sized.panorama.equirect_height == 315 and math.pi / 315 <= 1 / 100
    huge = load_recipe(write(tmp_path, SYNTH + "panorama: {face_size: 2048}\n", "huge.yaml"))
    assert huge.panorama.equirect_height == 4096
    given = load_recipe(write(tmp_path, SYNTH + "panorama: {face_size: 100, equirect_height: 64}\n", "given.yaml"))
    assert given.panorama.equirect_height == 64


@pytest.mark.parametrize("text, expected", [(4096, 4096), ("256MB", 256_000_000), ("1GiB", 2**30),
                                            ("1.5 kib", 1536), ("10 b", 10), ("2gb", 2_000_000_000)])
def test_parse_size(text, expected):
    assert parse_size(text) == expected


@pytest.mark.parametrize("text", ["", "MB", "12 parsecs", "1e3MB", "-5"])
def test_parse_size_rejects(text):
    with pytest.raises(ValueError, match="cannot read"):
        parse_size(text)


# ---------------------------------------------------------------- overrides

def test_apply_overrides_sets_dotted_keys_on_a_copy():
    data = {"inputs": {"format": "synthetic"}, "panorama": {"face_size": 128}}
    result = apply_overrides(data, {"panorama.format": "equirect", "depth.encoding": "linear",
                                    "inputs.synthetic.seed": 7, "renderer.settings.bvh.leaf_size": 4,
                                    "camera": {"width": 320}})
    assert result == {"inputs": {"format": "synthetic", "synthetic": {"seed": 7}},
                      "panorama": {"face_size": 128, "format": "equirect"}, "depth": {"encoding": "linear"},
                      "renderer": {"settings": {"bvh": {"leaf_size": 4}}}, "camera": {"width": 320}}
    assert data == {"inputs": {"format": "synthetic"}, "panorama": {"face_size": 128}}
    recipe = recipe_from_dict(result, ".")
    assert (recipe.panorama.format, recipe.depth.encoding, recipe.inputs.synthetic.seed) == ("equirect", "linear", 7)


def test_apply_overrides_rejects_paths_outside_the_schema():
    with pytest.raises(RecipeError) as info:
        apply_overrides({"camera": {"width": 224}}, {"panorama.fromat": "equirect", "camera.width.px": 3,
                                                     "depht.dmin": 1, "a..b": 1, "depth.dmin": 0.2})
    assert str(info.value).splitlines() == [
        "<overrides>: panorama.fromat: unknown key; did you mean 'format'?",
        "<overrides>: camera.width.px: camera.width holds a value, not a section",
        "<overrides>: depht: unknown key; did you mean 'depth'?",
        "<overrides>: a..b: empty part in a dotted path",
    ]


def test_apply_overrides_needs_a_mapping_to_descend_into():
    with pytest.raises(RecipeError, match="depth: expected a mapping in the recipe, got a list"):
        apply_overrides({"depth": [1]}, {"depth.dmin": 0.2})


def test_load_recipe_applies_overrides_before_validation(tmp_path):
    path = write(tmp_path, SYNTH + "panorama: {format: cubemap}\n", "abl.yaml")
    assert load_recipe(path, {"panorama.format": "equirect"}).panorama.format == "equirect"
    with pytest.raises(RecipeError, match=r"abl.yaml: camera.hfov_deg: must be > 0 and < 180, got 200"):
        load_recipe(path, {"camera.hfov_deg": 200})


def test_with_overrides_takes_command_line_values(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    recipe = load_recipe(write(tmp_path, SYNTH, "demo.yaml"))
    run = recipe.with_overrides(out="here", workers=2, limit=4, executor=None, overrides={"depth.dmax": 20})
    assert (run.output.dir, run.workers, run.inputs.limit, run.executor) == (tmp_path / "here", 2, 4, "local")
    assert run.depth.dmax == 20.0
    assert run.source == recipe.source
    assert recipe.with_overrides() is recipe
    assert recipe_hash(recipe.with_overrides(out="o", workers=2)) == recipe_hash(recipe)
    assert recipe_hash(run) != recipe_hash(recipe)  # limit changes what gets built
    with pytest.raises(RecipeError, match="demo.yaml: workers: must be >= 1, got 0"):
        recipe.with_overrides(workers=0)


# ---------------------------------------------------------------- key paths named in dataforge's own text

SECTIONS = sorted({path.split(".")[0] for path in schema_paths() if "." in path})
SECTION = rf"(?<![\w.])(?:{'|'.join(SECTIONS)})"
KEY_MENTION = re.compile(SECTION + r"(?:\.[a-z_]+)+(?![\w(.])")  # "depth.dmin"; not "renderer.render(" (a call)
KEY_BEFORE_PLACEHOLDER = re.compile(SECTION + r"(?:\.[a-z_]+)*\.$")  # f"recovery.agent.{name}"


NOT_RECIPE_KEYS = {"description.py"}  # its key paths are meta/info.json's ("panorama.columns"), not a recipe's


def key_mentions():
    """(file:line, mention) of every dotted recipe-looking path in the string literals, docstrings and f-string
    parts of the dataforge package; a mention ending in "." stands before an f-string placeholder."""
    for file in sorted((Path(__file__).resolve().parents[1] / "dataforge").rglob("*.py")):
        if file.name in NOT_RECIPE_KEYS:
            continue
        for node in ast.walk(ast.parse(file.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                for match in KEY_MENTION.finditer(node.value):
                    yield f"{file.name}:{node.lineno}", match.group(0)
            if isinstance(node, ast.JoinedStr):
                for part, after in zip(node.values, node.values[1:]):
                    match = isinstance(part, ast.Constant) and isinstance(after, ast.FormattedValue) and \
                        KEY_BEFORE_PLACEHOLDER.search(part.value)
                    if match:
                        yield f"{file.name}:{node.lineno}", match.group(0)


def is_free_form(key: str) -> bool:
    try:
        apply_overrides({}, {f"{key}.any_name": None})
    except RecipeError:
        return False
    return True


def test_every_recipe_key_named_in_a_message_or_docstring_exists():
    mentions = list(key_mentions())
    assert len(mentions) > 20  # the scan finds them: messages name recipe keys throughout
    wrong = []
    for where, mention in mentions:
        key = mention.rstrip(".")
        try:  # a recipe key, or a key below the free-form renderer.settings
            apply_overrides({}, {key: None})
        except RecipeError as err:
            wrong.append(f"{where}: {mention}: {err.problems[0].message}")
            continue
        if mention.endswith(".") and not any(p.startswith(mention) for p in schema_paths()) and \
                not is_free_form(key):
            wrong.append(f"{where}: {mention}: {key} has no keys below it")
    assert wrong == []


def test_workers_default_to_auto_the_cores_this_process_may_use(monkeypatch):
    import os

    recipe = recipe_from_dict({"inputs": {"format": "synthetic"}}, ".")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 2, 5})   # as taskset -c 0,2,5 would leave it
    assert recipe.workers == "auto" and recipe.worker_count == 3
    assert recipe_from_dict({"inputs": {"format": "synthetic"}, "workers": 4}, ".").worker_count == 4
    with pytest.raises(RecipeError, match="workers: expected one of 'auto', got 'all'"):
        recipe_from_dict({"inputs": {"format": "synthetic"}, "workers": "all"}, ".")
    assert recipe_hash(recipe) == recipe_hash(recipe.with_overrides(workers=1))   # not part of the content
