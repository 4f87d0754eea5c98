"""recipes/monodream.yaml: the seed method's settings, and a tiny build of it on synthetic inputs."""
from pathlib import Path

import pyarrow.parquet as pq

from dataforge.builder import build
from dataforge.description import DatasetDescription
from dataforge.recipe import load_recipe
from dataforge.validate import validate
from tests.build_helpers import demo_cache  # noqa: F401 - autouse fixture

MONODREAM = Path(__file__).resolve().parents[1] / "recipes" / "monodream.yaml"
TINY = {"inputs": {"format": "synthetic", "limit": 1, "synthetic": {"episodes": 2}}, "camera.width": 32,
        "camera.height": 32, "panorama.face_size": 32}


def test_it_sets_up_the_seed_method_on_r2r_ce():
    recipe = load_recipe(MONODREAM)
    assert (recipe.history.frames, recipe.future_actions, recipe.history.source) == (8, 3, "primitive")
    camera = recipe.camera
    assert (camera.width, camera.height, camera.hfov_deg, camera.sensor_height_m) == (224, 224, 90.0, 1.25)
    assert recipe.inputs.format == "r2r_ce" and recipe.depth.encoding == "log"
    assert recipe.writes_frames_table and recipe.prompts.conversations


def test_its_prompts_show_the_history_then_the_view_then_the_instruction_then_the_question():
    template = load_recipe(MONODREAM).prompts.action.template
    places = [template.index(p) for p in ("{history}", "{current_image}", "{instruction}", "{K}")]
    assert places == sorted(places)


def test_a_tiny_build_of_it(tmp_path):
    recipe = load_recipe(MONODREAM).with_overrides(out=tmp_path / "out", overrides=TINY)
    build(recipe, progress=False)
    out = tmp_path / "out"
    assert validate(out, progress=False) == []
    assert set(DatasetDescription.read(out).tables) == {"steps", "reasoning", "frames"}
    row = pq.read_table(sorted((out / "data" / "steps").glob("*.parquet"))).to_pylist()[-1]
    assert len(row["history"]) == 8 and len(row["history_frames"]) == 8
    human, gpt = row["conversations_action"]
    assert human["value"].startswith("Here is the video of what you have seen")
    assert human["value"].count("<image>") == 9 and gpt["value"] == row["actions_text"]
