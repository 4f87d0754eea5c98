"""Prompts: one per enabled task and instruction variant, from the recipe's templates, with an image token per
input image; conversations in the LLaVA form."""
import pyarrow.parquet as pq
import pytest

from dataforge.builder import build
from dataforge.recipe import PromptsConfig, RecipeError, load_recipe
from dataforge.prompts import reasoning_prompt, step_prompt, step_prompts
from tests.build_helpers import DEMO_RECIPE, demo_cache  # noqa: F401 - autouse fixture

TASKS = ["action", "pano_rgb", "next_pano_depth", "instruction_reasoning"]
DEFAULT = PromptsConfig()
IMAGE_TOKEN = DEFAULT.image_token


def test_both_variants_for_panorama_tasks_but_action_always_has_the_instruction():
    prompts = step_prompts(TASKS, DEFAULT, "Go to the kitchen.", 3, 3)
    assert [(p["task"], p["with_instruction"]) for p in prompts] == [
        ("action", True), ("pano_rgb", True), ("pano_rgb", False), ("next_pano_depth", True),
        ("next_pano_depth", False)]
    for p in prompts:
        assert p["text"].count(IMAGE_TOKEN) == 3 + 1  # history frames, then the current view
        assert ("Go to the kitchen." in p["text"]) == p["with_instruction"]
    assert "next 3 actions" in prompts[0]["text"]


def test_the_default_templates_read_as_before():
    assert step_prompt(DEFAULT, "action", " Go. ", 2, 3) == (
        'You are a navigation agent in an indoor environment. Your instruction is: "Go." These are 2 frames from '
        'your past observations: <image> <image>. This is your current view: <image>. What are your next 3 '
        'actions?')
    assert step_prompt(DEFAULT, "pano_rgb", None, 0, 3) == (
        "You are a navigation agent in an indoor environment. This is your current view: <image>. Imagine the "
        "panorama around you now: the four 90-degree views to your left, front, right and back.")


def test_panorama_wording_follows_the_format():
    cubemap = step_prompts(["pano_rgb"], DEFAULT, "x", 0, 3)[0]["text"]
    equirect = step_prompts(["pano_rgb"], DEFAULT, "x", 0, 3, "equirect")[0]["text"]
    assert "left, front, right and back" in cubemap
    assert "equirectangular" in equirect
    assert IMAGE_TOKEN + "." in cubemap and cubemap.count(IMAGE_TOKEN) == 1  # no history at step 0


def test_reasoning_prompt_marks_every_frame():
    assert reasoning_prompt(DEFAULT, 8).count(IMAGE_TOKEN) == 8


def recipe_with(**overrides):
    return load_recipe(DEMO_RECIPE, {f"prompts.{key}": value for key, value in overrides.items()})


def test_a_template_puts_the_placeholders_where_it_says():
    recipe = recipe_with(**{"action.template": "Video: {history_images}. Now: {current_image}. Do: {instruction}. "
                                               "Next {K}?", "image_token": "<img>"})
    assert step_prompt(recipe.prompts, "action", "go left", 2, 3) == \
        "Video: <img> <img>. Now: <img>. Do: go left. Next 3?"


@pytest.mark.parametrize("key, template, message", [
    ("action.template", "{history}{current_image} {instr}",
     "prompts.action.template: unknown placeholder {instr}; the placeholders are {current_image}, {history}, "
     "{history_images}, {instruction}, {K}, {panorama_words}"),
    ("pano_rgb.without_instruction", "{history}{current_image} {instruction}",
     "prompts.pano_rgb.without_instruction: unknown placeholder {instruction}"),
    ("action.template", "{history} {instruction}",
     "prompts.action.template: must contain {current_image} exactly once, found 0"),
    ("action.template", "{history}{history_images}{current_image}",
     "prompts.action.template: must contain {history} or {history_images} exactly once, found 2"),
    ("action.answer", "{answer!r}", "prompts.action.answer: write {answer} plainly"),
    ("instruction_reasoning.template", "{frame_images} {K}",
     "prompts.instruction_reasoning.template: unknown placeholder {K}"),
    ("history", "{history_images", "prompts.history: is not a valid template"),
])
def test_a_bad_template_is_one_line_naming_its_key(key, template, message):
    with pytest.raises(RecipeError) as err:
        recipe_with(**{key: template})
    assert len(err.value.lines()) == 1 and message in err.value.lines()[0]
    assert err.value.lines()[0].startswith(str(DEMO_RECIPE))


def test_conversations_columns_in_the_llava_form(tmp_path):
    overrides = {"inputs.limit": 1, "camera.width": 32, "camera.height": 32, "panorama.face_size": 32,
                 "history.frames": 2, "prompts.conversations": True, "prompts.with_instruction": "both",
                 "tasks": ["action", "pano_rgb", "instruction_reasoning"]}
    recipe = load_recipe(DEMO_RECIPE).with_overrides(out=tmp_path / "out", overrides=overrides)
    build(recipe, progress=False)
    steps = pq.read_table(sorted((tmp_path / "out" / "data" / "steps").glob("*.parquet"))).to_pylist()
    row = steps[3]
    assert [k for k in row if k.startswith("conversations")] == [
        "conversations_action", "conversations_pano_rgb", "conversations_pano_rgb_no_instruction"]
    action = row["conversations_action"]
    assert [m["from"] for m in action] == ["human", "gpt"]
    assert action[0]["value"] == row["prompts"][0]["text"] and action[1]["value"] == row["actions_text"]
    assert action[0]["value"].count("<image>") == len(row["history"]) + 1
    assert row["conversations_pano_rgb"][1]["value"] == "<image> <image> <image> <image>"  # the four faces
    assert row["instruction"] not in row["conversations_pano_rgb_no_instruction"][0]["value"]
    reasoning = pq.read_table(sorted((tmp_path / "out" / "data" / "reasoning").glob("*.parquet"))).to_pylist()[0]
    assert reasoning["conversations_instruction_reasoning"] == [
        {"from": "human", "value": reasoning["prompt"]}, {"from": "gpt", "value": reasoning["instruction"].strip()}]
