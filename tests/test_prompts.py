"""Prompts: one per enabled task and instruction variant, with an <image> marker per input image."""
from dataforge.prompts import IMAGE_TOKEN, reasoning_prompt, step_prompts

TASKS = ["action", "pano_rgb", "next_pano_depth", "instruction_reasoning"]


def test_both_variants_for_panorama_tasks_but_action_always_has_the_instruction():
    prompts = step_prompts(TASKS, "Go to the kitchen.", 3, 3, "both")
    assert [(p["task"], p["with_instruction"]) for p in prompts] == [
        ("action", True), ("pano_rgb", True), ("pano_rgb", False), ("next_pano_depth", True),
        ("next_pano_depth", False)]
    for p in prompts:
        assert p["text"].count(IMAGE_TOKEN) == 3 + 1  # history frames, then the current view
        assert ("Go to the kitchen." in p["text"]) == p["with_instruction"]
    assert "next 3 actions" in prompts[0]["text"]


def test_panorama_wording_follows_the_format():
    cubemap = step_prompts(["pano_rgb"], "x", 0, 3, "with")[0]["text"]
    equirect = step_prompts(["pano_rgb"], "x", 0, 3, "with", "equirect")[0]["text"]
    assert "left, front, right and back" in cubemap
    assert "equirectangular" in equirect
    assert IMAGE_TOKEN + "." in cubemap and cubemap.count(IMAGE_TOKEN) == 1  # no history at step 0


def test_reasoning_prompt_marks_every_frame():
    assert reasoning_prompt(8).count(IMAGE_TOKEN) == 8
