"""Bad input through the real CLI: every case gets exactly one line on stderr naming the file and the field,
exit code 2, no traceback, and no output folder.

The corpus covers recipes, R2R-CE episode files and scene meshes; mesh problems are found by a worker
process while it renders, so those cases run with two workers and check that the error crosses the process
boundary intact.
"""
import copy
import gzip
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import trimesh
import yaml
from PIL import Image
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dataforge.builder import build
from dataforge.errors import InputError
from dataforge.recipe import RecipeError, recipe_from_dict, schema_paths
from build_helpers import demo_cache, run_cli, small_recipe  # noqa: F401 - demo_cache is an autouse fixture

DELETE = object()


def value_at(data: dict, dotted: str):
    """The value at ``"a.b.c"`` in nested ``data``; None where a part is missing or not a mapping."""
    for part in dotted.split("."):
        data = data.get(part) if isinstance(data, dict) else None
    return data


def edited(data: dict, changes: dict) -> dict:
    """A deep copy of nested ``data`` with ``{"a.b[0].c": value}`` set (DELETE removes the key), without any
    checking, to make input the recipe loader would refuse."""
    data = copy.deepcopy(data)
    for dotted, value in changes.items():
        node, parts = data, dotted.replace("[", ".[").split(".")
        for part in parts[:-1]:
            node = node[int(part[1:-1])] if part.startswith("[") else node.setdefault(part, {})
        last = int(parts[-1][1:-1]) if parts[-1].startswith("[") else parts[-1]
        if value is DELETE:
            del node[last]
        else:
            node[last] = value
    return data


def assert_refused(capsys, recipe: Path, file, field: str, message: str, *extra) -> str:
    """Run ``dataforge build recipe *extra`` and check the one-line refusal; returns the line."""
    out = recipe.parent / "out"
    code, err, stdout = run_cli(capsys, "build", recipe, "--out", out, *extra)
    assert code == 2, err
    assert len(err) == 1, err
    line = err[0]
    assert line.startswith(f"dataforge: error: {': '.join(str(p) for p in (file, field) if p)}: "), line
    assert message in line and "Traceback" not in line, line
    assert not out.exists() and stdout == ""
    return line


# ---------------------------------------------------------------- recipes

RECIPE_CASES = {
    # case: (changes to the small demo recipe, field, message fragment)
    "unknown top-level key": ({"cameras": {"width": 64}}, "cameras", "unknown key; did you mean 'camera'?"),
    "unknown nested key": ({"camera.fov": 90}, "camera.fov", "unknown key"),
    "key in the wrong section": ({"camera.dmin": 0.5}, "camera.dmin", "did you mean 'depth.dmin'?"),
    "string for an integer": ({"camera.width": "wide"}, "camera.width", "expected an integer or null, got 'wide'"),
    "float for an integer": ({"workers": 1.5}, "workers", "expected an integer or one of 'auto', got 1.5"),
    "bool for a number": ({"depth.dmax": True}, "depth.dmax", "expected a number or null, got true"),
    "mapping for a number": ({"actions.forward_step_m": {"m": 1}}, "actions.forward_step_m", "got a mapping"),
    "list for a section": ({"depth": [1, 2]}, "depth", "expected a mapping, got a list"),
    "dmin >= dmax": ({"depth.dmin": 10.0, "depth.dmax": 5.0}, "depth.dmin", "must be less than dmax"),
    "zero hfov": ({"camera.hfov_deg": 0}, "camera.hfov_deg", "must be > 0 and < 180"),
    "negative hfov": ({"camera.hfov_deg": -30}, "camera.hfov_deg", "must be > 0 and < 180"),
    "hfov of 180": ({"camera.hfov_deg": 180}, "camera.hfov_deg", "must be > 0 and < 180"),
    "infinite sensor height": ({"camera.sensor_height_m": math.inf}, "camera.sensor_height_m", "finite"),
    "tiny face": ({"panorama.face_size": 4}, "panorama.face_size", "must be >= 8"),
    "quality over 100": ({"images.quality": 101}, "images.quality", "must be >= 1 and <= 100"),
    "huge face": ({"panorama.face_size": 100_000}, "panorama.face_size", "must be >= 8 and <= 4096"),
    "huge camera": ({"camera.width": 100_000}, "camera.width", "must be >= 8 and <= 4096"),
    "huge equirect": ({"panorama.equirect_height": 5000}, "panorama.equirect_height", "<= 4096"),
    "huge history": ({"history.frames": 10_000, "history.policy": "repeat"}, "history.frames", "<= 64"),
    "huge future": ({"future_actions": 10**6}, "future_actions", "<= 100"),
    "a billion episodes": ({"inputs.synthetic.episodes": 10**9}, "inputs.synthetic.episodes", "<= 100000"),
    "negative seed": ({"inputs.synthetic.seed": -1}, "inputs.synthetic.seed", "must be >= 0 and <= 4294967295"),
    "huge rollouts": ({"recovery.rollouts": 10**6}, "recovery.rollouts", "<= 100"),
    "huge rollout steps": ({"recovery.max_steps": 10**9}, "recovery.max_steps", "<= 10000"),
    "huge burst": ({"recovery.max_burst": 10**9}, "recovery.max_burst", "<= 100"),
    "terabyte shards": ({"output.shard_bytes": "1TB"}, "output.shard_bytes", "<= 10000000000"),
    "terabyte row groups": ({"output.row_group_bytes": "1TB"}, "output.row_group_bytes", "<= 10000000000"),
    "negative history": ({"history.frames": -1}, "history.frames", "must be >= 0"),
    "zero turn": ({"actions.turn_step_deg": 0}, "actions.turn_step_deg", "must be > 0 and <= 180"),
    "misspelt choice": ({"panorama.format": "cubemaps"}, "panorama.format", "did you mean 'cubemap'?"),
    "unknown codec": ({"images.codec": "gif"}, "images.codec", "expected one of 'jpeg', 'png', 'webp'"),
    "unreadable size": ({"output.shard_bytes": "12 parsecs"}, "output.shard_bytes", "cannot read '12 parsecs'"),
    "zero shard size": ({"output.shard_bytes": 0}, "output.shard_bytes", "must be > 0"),
    "format missing": ({"inputs.format": DELETE}, "inputs.format", "required key is missing"),
    "r2r_ce without a path": ({"inputs": {"format": "r2r_ce"}}, "inputs.path", "required key is missing"),
    "languages outside rxr_ce": ({"inputs.languages": ["en-US"]}, "inputs.languages", "only valid with"),
    "panorama task without panorama": ({"panorama.enabled": False, "tasks": ["action", "pano_rgb"]}, "tasks[1]",
                                       "needs panorama.enabled: true"),
    "listed twice": ({"tasks": ["action", "action"]}, "tasks[1]", "is listed twice"),
    "template without amount": ({"actions.wording.forward": "go ahead"}, "actions.wording.forward",
                                "must contain {amount}"),
    "template indexing the amount": ({"actions.wording.forward": "go {amount[0]} cm"}, "actions.wording.forward",
                                     "{amount[0]} looks inside the amount; write {amount}"),
    "template with a bad format spec": ({"actions.wording.left": "turn {amount:zz} degrees"},
                                        "actions.wording.left", "is not a valid template (Unknown format code 'z'"),
    "template with a bad conversion": ({"actions.wording.right": "turn {amount!x} degrees"},
                                       "actions.wording.right", "is not a valid template"),
    "unknown error policy": ({"on_error": "ignore"}, "on_error", "expected one of 'stop', 'skip'"),
    "custom reader that does not import": ({"inputs": {"format": "no_such_module:read", "path": "x"}},
                                           "inputs.format", "cannot import 'no_such_module'"),
}


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    """The small demo recipe as plain data."""
    return yaml.safe_load(small_recipe(tmp_path_factory.mktemp("base")).read_text())


@pytest.mark.parametrize("case", RECIPE_CASES)
def test_a_bad_recipe_is_one_line_naming_its_file_and_field(case, small_data, tmp_path, capsys):
    changes, field, message = RECIPE_CASES[case]
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text(yaml.safe_dump(edited(small_data, changes)))
    assert_refused(capsys, recipe, recipe, field, message)


RECIPE_TEXTS = {
    "invalid YAML": ("camera: {width: 64\n", "line 2, column 1", "invalid YAML"),
    "empty file": ("", "", "the recipe is empty"),
    "a list, not a mapping": ("- camera\n- depth\n", "", "expected a mapping of recipe sections"),
    "duplicate key": ("inputs: {format: synthetic}\ncamera: {width: 64}\ncamera: {width: 32}\n", "line 3, column 1",
                      "duplicate key 'camera'"),
    "tab indentation": ("inputs:\n\tformat: synthetic\n", "line 2, column 1", "invalid YAML"),
    # 500 bytes that expand to 9**9 values: refused before anything is built from them
    "alias bomb": ("inputs: {format: synthetic}\nrenderer:\n  settings:\n    a: &a [x, x, x, x, x, x, x, x, x]\n"
                   + "".join(f"    {c}: &{c} [{', '.join([f'*{p}'] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi")),
                   "line 9, column 8", "holds more than 100000 values once its aliases are expanded"),
    "alias to itself": ("inputs: {format: synthetic}\nrenderer: {settings: {a: &a [*a]}}\n", "line 2, column 26",
                        "an alias refers to a node that contains it"),
    "deeply nested flow list": ("inputs: {format: synthetic}\nrenderer: {settings: {a: " + "[" * 100_000
                                + "]" * 100_000 + "}}\n", "line 2, column 124", "nested deeper than 100 levels"),
    "deeply nested block list": ("inputs: {format: synthetic}\nrenderer:\n  settings:\n    a:"
                                 + "".join("\n" + "  " * (i + 2) + "- " for i in range(150)) + "x\n",
                                 "line 102, column", "nested deeper than 100 levels"),
}


@pytest.mark.parametrize("case", RECIPE_TEXTS)
def test_a_recipe_that_is_not_a_mapping_of_sections_is_one_line(case, tmp_path, capsys):
    text, where, message = RECIPE_TEXTS[case]
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text(text)
    code, err, _ = run_cli(capsys, "build", recipe, "--out", tmp_path / "out")
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"dataforge: error: {recipe}: {where}") and message in err[0], err
    assert not (tmp_path / "out").exists()


def test_a_recipe_file_that_does_not_exist_is_one_line(tmp_path, capsys):
    code, err, _ = run_cli(capsys, "build", tmp_path / "nope.yaml")
    assert code == 2 and err == [f"dataforge: error: {tmp_path / 'nope.yaml'}: cannot read the recipe: "
                                 "No such file or directory"]


SPEC_CASES = {
    # case: (spec text after "base: recipe.yaml", field, message fragment)
    "misspelt key": ("varaints: [{name: a, set: {}}]\n", "varaints", "unknown key; did you mean 'variants'?"),
    "grid value not a list": ("grid: {depth.encoding: log}\n", "grid.depth.encoding", "must be a non-empty list"),
    "variant without a name": ("variants: [{set: {depth.colormap: jet}}]\n", "variants[0].name",
                               "required key is missing"),
    "duplicate key": ("grid: {depth.encoding: [log]}\ngrid: {depth.encoding: [linear]}\n", "line 3, column 1",
                      "duplicate key 'grid'"),
    "unknown recipe key": ("grid: {depth.encodnig: [log]}\n", "depth.encodnig", "did you mean 'encoding'?"),
}


@pytest.mark.parametrize("case", SPEC_CASES)
def test_a_bad_ablation_spec_is_one_line_naming_its_file_and_field(case, small_data, tmp_path, capsys):
    text, field, message = SPEC_CASES[case]
    (tmp_path / "recipe.yaml").write_text(yaml.safe_dump(small_data))
    spec = tmp_path / "spec.yaml"
    spec.write_text("base: recipe.yaml\n" + text)
    file = tmp_path / "recipe.yaml" if case == "unknown recipe key" else spec  # the base recipe gets the key
    code, err, stdout = run_cli(capsys, "ablate", spec)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"dataforge: error: {file}: {field}: ") and message in err[0], err
    assert not (tmp_path / "build").exists() and stdout == ""


# ---------------------------------------------------------------- episode files (R2R-CE)

EPISODE = "episodes[0] (episode_id=1)"
EPISODE_CASES = {
    # case: (changes to the episode file, changes to the ground truth, which file, field, message fragment)
    "episodes not a list": ({"episodes": {"1": {}}}, {}, "episodes", "episodes", "expected a list of episodes"),
    "missing start position": ({"episodes[0].start_position": DELETE}, {}, "episodes",
                               f"{EPISODE}.start_position", "missing"),
    "missing instruction text": ({"episodes[0].instruction": {}}, {}, "episodes",
                                 f"{EPISODE}.instruction.instruction_text", "missing"),
    "missing scene id": ({"episodes[0].scene_id": DELETE}, {}, "episodes", f"{EPISODE}.scene_id", "missing"),
    "NaN position": ({"episodes[0].start_position": [math.nan, 0.0, 0.0]}, {}, "episodes",
                     f"{EPISODE}.start_position", "not finite"),
    "two coordinates": ({"episodes[0].start_position": [1.0, 2.0]}, {}, "episodes", f"{EPISODE}.start_position",
                        "expected [x, y, z] numbers"),
    "string coordinate": ({"episodes[0].reference_path[1]": [0.0, "up", 1.0]}, {}, "episodes",
                          f"{EPISODE}.reference_path[1]", "expected [x, y, z] numbers"),
    "non-unit quaternion": ({"episodes[0].start_rotation": [0.0, 0.0, 0.0, 2.0]}, {}, "episodes",
                            f"{EPISODE}.start_rotation", "unit"),
    "quaternion about X": ({"episodes[0].start_rotation": [0.7071068, 0.0, 0.0, 0.7071068]}, {}, "episodes",
                           f"{EPISODE}.start_rotation", "yaw"),
    "three-component quaternion": ({"episodes[0].start_rotation": [0.0, 0.0, 1.0]}, {}, "episodes",
                                   f"{EPISODE}.start_rotation", "expected a quaternion [x, y, z, w]"),
    "boolean episode id": ({"episodes[0].episode_id": True}, {}, "episodes", "episodes[0].episode_id",
                           "expected an integer or a non-empty string"),
    "duplicate episode id": ({"episodes[1].episode_id": 1}, {}, "episodes", "episodes[1] (episode_id=1).episode_id",
                             "duplicate episode id"),
    "negative goal radius": ({"episodes[0].goals[0].radius": -1}, {}, "episodes", f"{EPISODE}.goals[0].radius",
                             "expected a positive number"),
    "unknown action id": ({}, {"1.actions[2]": 7}, "gt", '["1"].actions[2]', "unknown action id 7"),
    "boolean action id": ({}, {"1.actions[1]": True}, "gt", '["1"].actions[1]', "unknown action id True"),
    "fractional action id": ({}, {"1.actions[3]": 1.0}, "gt", '["1"].actions[3]', "unknown action id 1.0"),
    "boolean coordinate": ({}, {"1.locations[2]": [0.0, True, 1.0]}, "gt", '["1"].locations[2]',
                           "expected [x, y, z] numbers"),
    "stop before the end": ({}, {"1.forward_steps": DELETE, "1.actions[0]": 0}, "gt", '["1"].actions[0]',
                            "STOP before the last action"),
    "locations disagree with the actions": ({}, {"1.locations[1]": DELETE}, "gt", '["1"].locations',
                                            "locations for"),
    "location far from the previous one": ({}, {"1.locations[3]": [50.0, 0.0, 50.0]}, "gt", '["1"].locations[3]',
                                           "more than twice"),
    "first location is not the start": ({}, {"1.locations[0]": [9.0, 9.0, 9.0]}, "gt", '["1"].locations[0]',
                                        "from the start position"),
    "forward count disagrees": ({}, {"1.forward_steps": 1}, "gt", '["1"].forward_steps', "forwards"),
    "missing scene": ({"episodes[0].scene_id": "demo/house_9/house_9.glb"}, {}, "scenes", "episode 1.scene_id",
                      "no scene file for 'demo/house_9/house_9.glb'"),
    "no ground truth": ({}, {"1": DELETE}, "split", "episode 1.actions", "missing: no ground truth"),
    "empty instruction": ({"episodes[0].instruction.instruction_text": " "}, {}, "episodes",
                          f"{EPISODE}.instruction.instruction_text", "the instruction is empty"),
    "location beyond any scene": ({}, {"1.locations[1]": [1e308, 0.0, 0.0]}, "gt", '["1"].locations[1]',
                                  "beyond 1e+06 m"),
}


@pytest.fixture
def split(tmp_path, scene_demo, scene_demo_episodes):
    """``split(episodes, ground_truth, raw=, scenes=, overrides=) -> recipe``: the first two episodes of the
    demo split with those changes (``raw`` bytes replace a whole file) in tmp_path, and a recipe reading them
    with scenes from ``scenes``. ``split.files`` maps episodes, gt, scenes, split to the path an error names."""
    scenes_root, _ = scene_demo
    folder = tmp_path / "episodes" / "demo"
    folder.mkdir(parents=True)
    files = {"episodes": folder / "demo.json.gz", "gt": folder / "demo_gt.json.gz", "scenes": scenes_root,
             "split": folder.parent}
    first_two = {**scene_demo_episodes[0], "episodes": scene_demo_episodes[0]["episodes"][:2]}

    def write(episodes=None, ground_truth=None, raw=None, scenes=scenes_root, overrides=None):
        content = {"episodes": edited(first_two, episodes or {}), "gt": edited(scene_demo_episodes[1],
                                                                               ground_truth or {})}
        for name in ("episodes", "gt"):
            data = (raw or {}).get(name)
            files[name].write_bytes(data if data is not None else gzip.compress(json.dumps(content[name]).encode()))
        inputs = {"format": "r2r_ce", "path": str(folder.parent), "split": "demo", "scenes_root": str(scenes),
                  "up_axis": "y"}
        return small_recipe(tmp_path, {"inputs": inputs, "output.shard_bytes": "100kB", **(overrides or {})})

    write.files = files
    return write


@pytest.mark.parametrize("case", EPISODE_CASES)
def test_a_bad_episode_is_one_line_naming_its_file_field_and_episode(case, split, capsys):
    episodes, ground_truth, which, field, message = EPISODE_CASES[case]
    recipe = split(episodes, ground_truth)
    assert_refused(capsys, recipe, split.files[which], field, message)


@pytest.mark.parametrize("raw, message", [
    (b"\x1f\x8b\x08\x00 this is not gzip", "cannot read"),
    (gzip.compress(b'{"episodes": [ {"episode_id": 1,'), "invalid JSON: Expecting"),
    (gzip.compress(b'{"episodes": "\xff"}'), "not UTF-8 text"),
    (b"", "invalid JSON"),
], ids=["bad gzip", "truncated JSON", "not UTF-8", "empty file"])
def test_an_unreadable_episode_file_is_one_line_naming_it(raw, message, split, capsys):
    assert_refused(capsys, split(raw={"episodes": raw}), split.files["episodes"], "", message)


# ---------------------------------------------------------------- meshes (found while rendering)

MESH_CASES = {
    # case: (scene_id under the scenes root, field, message fragment)
    "empty glb": ("broken/empty.glb", "mesh", "the mesh file is empty"),
    "random bytes": ("broken/noise.glb", "mesh", "cannot read the mesh"),
    "truncated glb": ("broken/half.glb", "mesh", "cannot read the mesh"),
    "no triangles": ("broken/points.obj", "mesh", "the mesh has no triangles"),
    "missing texture": ("broken/crate/crate.obj", "texture", "file not found"),
}


@pytest.fixture(scope="module")
def broken_scenes(tmp_path_factory, scene_demo) -> Path:
    """A scenes root holding the meshes of MESH_CASES."""
    house = (scene_demo[0] / "demo" / "house_0" / "house_0.glb").read_bytes()
    root = tmp_path_factory.mktemp("broken_scenes")
    (root / "broken" / "crate").mkdir(parents=True)
    (root / "broken" / "empty.glb").write_bytes(b"")
    (root / "broken" / "noise.glb").write_bytes(bytes(range(256)) * 8)
    (root / "broken" / "half.glb").write_bytes(house[: len(house) // 2])
    (root / "broken" / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    crate = trimesh.creation.box((4.0, 3.0, 4.0))
    crate.visual = trimesh.visual.TextureVisuals(uv=crate.vertices[:, :2] / 4 + 0.5,
                                                 image=Image.new("RGB", (4, 4), (200, 120, 40)))
    crate.export(root / "broken" / "crate" / "crate.obj")
    for texture in (root / "broken" / "crate").glob("*.png"):
        texture.unlink()
    return root


@pytest.mark.parametrize("case", MESH_CASES)
def test_a_bad_mesh_found_by_a_worker_is_one_line_and_the_build_removes_its_folder(case, split, broken_scenes,
                                                                                    capsys):
    scene_id, field, message = MESH_CASES[case]
    recipe = split({"episodes[0].scene_id": scene_id, "episodes[1].scene_id": scene_id}, scenes=broken_scenes)
    assert_refused(capsys, recipe, broken_scenes / scene_id, field, message, "--workers", "2")


def test_a_mesh_error_raised_in_a_worker_arrives_whole(split, broken_scenes):
    recipe = split({"episodes[0].scene_id": "broken/half.glb", "episodes[1].scene_id": "broken/half.glb"},
                   scenes=broken_scenes)
    with pytest.raises(InputError) as caught:
        build(recipe, workers=2, progress=False)
    assert (caught.value.file, caught.value.field) == (str(broken_scenes / "broken" / "half.glb"), "mesh")
    assert "_run_in_worker" in str(caught.value.__cause__)  # the worker's traceback, as concurrent.futures adds it
    assert not (recipe.parent / "out").exists()


def test_a_failed_build_into_an_empty_folder_leaves_it_empty(split, broken_scenes, capsys):
    recipe = split({"episodes[0].scene_id": "broken/noise.glb", "episodes[1].scene_id": "broken/noise.glb"},
                   scenes=broken_scenes)
    (recipe.parent / "out").mkdir()
    code, err, _ = run_cli(capsys, "build", recipe, "--out", recipe.parent / "out")
    assert code == 2 and len(err) == 1 and "noise.glb: mesh: cannot read the mesh" in err[0]
    assert list((recipe.parent / "out").iterdir()) == []


def test_a_renderer_setting_the_backend_does_not_take_names_the_recipe(split, capsys):
    recipe = split(overrides={"renderer.settings": {"sharpness": 3}})
    assert_refused(capsys, recipe, recipe, "renderer.settings.sharpness",
                   "renderer 'raycast' has no setting 'sharpness'", "--workers", "2")


def test_an_unknown_renderer_names_the_recipe(split, capsys):
    recipe = split(overrides={"renderer.name": "mitsuba"})
    assert_refused(capsys, recipe, recipe, "renderer.name", "unknown renderer 'mitsuba'")


def test_a_gl_renderer_that_cannot_start_is_one_line_before_any_episode_is_read(split, tmp_path):
    """No libEGL here (glcontext is pointed at a file that is not there): the build stops with one line naming
    the backend and the package, exit 2, before it reads the episodes (which are not even JSON)."""
    recipe = split(raw={"episodes": b"not json"}, overrides={"renderer.name": "gl"})
    env = {**os.environ, "GLCONTEXT_LINUX_LIBEGL": str(tmp_path / "nowhere" / "libEGL.so.1")}
    result = subprocess.run([sys.executable, "-m", "dataforge.cli", "build", str(recipe)], env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"dataforge: error: {recipe}: renderer.name: the gl renderer cannot start"), line
    assert "install libegl1" in line
    assert not (tmp_path / "out").exists()


def test_open3d_failing_to_load_libusb_is_one_line_with_the_fix(split, tmp_path):
    fake = tmp_path / "fake" / "open3d"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text(
        'raise ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")\n')
    recipe = split()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(fake.parent), os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run([sys.executable, "-m", "dataforge.cli", "build", str(recipe)], env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        f"dataforge: error: {recipe}: renderer.name: the raycast renderer needs open3d, which fails to import "
        "(libusb-1.0.so.0: cannot open shared object file: No such file or directory); install the system "
        "library libusb-1.0 (Debian/Ubuntu: apt-get install libusb-1.0-0), or use renderer.name: pybullet"]
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- fuzz: recipe_from_dict never crashes

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10, 1000) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8) | st.sampled_from(["synthetic", "r2r_ce", "256MB", "cubemap", "log", "x:y"]),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(
        st.text(st.characters(blacklist_categories=("Cc", "Zl", "Zp")), max_size=6), inner, max_size=3),
    max_leaves=6)


# Any key, line breaks included (possible in YAML as a quoted key): each problem must still be one line.
keys = st.text(st.characters(blacklist_categories=("Cs",)), max_size=10)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(schema_paths()) | keys, json_values, max_size=5), st.booleans())
def test_any_recipe_data_gives_a_recipe_or_a_recipe_error_with_one_line_per_problem(changes, synthetic):
    data = {"inputs": {"format": "synthetic"}} if synthetic else {}
    for dotted, value in changes.items():
        try:
            data = edited(data, {dotted: value})
        except (TypeError, AttributeError, ValueError, IndexError, KeyError):
            continue  # the path runs through a value that is not a mapping: nothing to set
    try:
        recipe = recipe_from_dict(data, "/recipes", source="fuzz.yaml")
    except RecipeError as err:
        lines = str(err).splitlines()
        assert len(lines) == len(err.problems) >= 1
        assert all(line.startswith("fuzz.yaml: ") and "\n" not in line for line in lines)
    else:  # what was given is what the recipe holds, and the recipe reads back as itself
        given = {dotted: value for dotted, value in changes.items() if dotted in schema_paths()
                 and isinstance(value, (bool, int, float)) and value_at(data, dotted) is value}
        assert {dotted: value_at(recipe.to_dict(), dotted) for dotted in given} == given
        assert recipe_from_dict(recipe.to_dict(), "/elsewhere", source="again.yaml").to_dict() == recipe.to_dict()


SYNTHETIC = {"inputs": {"format": "synthetic"}}
SWITCHES = [dotted for dotted in schema_paths()  # the settings whose default is true or false
            if isinstance(value_at(recipe_from_dict(SYNTHETIC, "/recipes", source="x.yaml").to_dict(), dotted), bool)]


def test_the_switches_are_the_recipes_on_off_settings():
    assert set(SWITCHES) >= {"panorama.enabled", "depth.raw_mm", "prompts.conversations", "recovery.enabled"}


@settings(max_examples=50, deadline=None)
@given(st.dictionaries(st.sampled_from(SWITCHES), st.booleans()))
def test_any_setting_of_the_switches_gives_the_recipe_that_holds_it(switches):
    recipe = recipe_from_dict(edited(SYNTHETIC, switches), "/recipes", source="fuzz.yaml")
    assert {dotted: value_at(recipe.to_dict(), dotted) for dotted in switches} == switches


@pytest.mark.parametrize("argv, message", [
    (["--workers", "0"], "argument --workers: must be >= 1, got 0"),
    (["--workers", "-1"], "argument --workers: must be >= 1, got -1"),
    (["--workers", "AUTO"], "argument --workers: expected auto or a whole number, got 'AUTO'"),
    (["--limit", "0"], "argument --limit: must be >= 1, got 0"),
    (["--limit", "abc"], "argument --limit: expected a whole number, got 'abc'"),
    (["--executor", "slurm"], "argument --executor: invalid choice: 'slurm'"),
])
def test_a_bad_command_line_argument_is_one_line_naming_the_argument(tmp_path, capsys, argv, message):
    recipe = small_recipe(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        run_cli(capsys, "build", recipe, *argv)
    err = capsys.readouterr().err.splitlines()
    assert exit_.value.code == 2 and len(err) == 1
    assert err[0].startswith(f"dataforge: error: {message}") and err[0].endswith("(see dataforge build --help)")
    assert not (tmp_path / "out").exists()


def test_a_huge_synthetic_set_with_a_limit_generates_only_the_limit(tmp_path, eco_cache, capsys):
    recipe = small_recipe(tmp_path, {"inputs.synthetic.episodes": 100_000, "inputs.limit": 2})
    code, err, _ = run_cli(capsys, "build", recipe, "--out", tmp_path / "out")
    assert code == 0, err
    generated = [p.name.split("-")[1] for p in (eco_cache / "synthetic").glob("seed0-*")]
    assert "episodes2" in generated and "episodes100000" not in generated


def test_an_episode_with_an_empty_instruction_is_skipped_with_on_error_skip(split):
    recipe = split({"episodes[0].instruction.instruction_text": ""}, overrides={"on_error": "skip"})
    summary = build(recipe, progress=False)
    assert [(s["episode_id"], "the instruction is empty" in s["reason"]) for s in summary.skipped_episodes] == \
        [("1", True)] and summary.episodes == 1
