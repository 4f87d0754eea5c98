"""Prompts of the training tasks, and which columns are each task's input and target.

Every prompt marks each input image with ``<image>``, in the order of the task's input columns (history
frames, oldest first, then the current frame), so a trainer swaps in its own image token.
"""
from __future__ import annotations

from dataclasses import dataclass

IMAGE_TOKEN = "<image>"


@dataclass(frozen=True)
class Task:
    """A training task: the columns it reads and the column that is its target."""

    name: str
    inputs: tuple[str, ...]
    target: str
    question: str
    description: str
    has_variant_without_instruction: bool

    def to_info(self) -> dict:
        return {"inputs": list(self.inputs), "target": self.target, "description": self.description}


_STEP_INPUTS = ("history", "rgb")
PANORAMA_WORDS = {"cubemap": "the four 90-degree views to your left, front, right and back",
                  "equirect": "one 360-degree equirectangular image centred on your heading"}

STEP_TASKS = {
    task.name: task for task in (
        Task("action", _STEP_INPUTS, "actions_text",
             "What are your next {k} actions?",
             "the next K merged actions in words", False),
        Task("pano_rgb", _STEP_INPUTS, "pano_rgb",
             "Imagine the panorama around you now: {panorama}.",
             "RGB panorama at this step", True),
        Task("pano_depth", _STEP_INPUTS, "pano_depth",
             "Imagine the depth of the panorama around you now: {panorama}.",
             "encoded depth panorama at this step", True),
        Task("next_pano_rgb", _STEP_INPUTS, "next_pano_rgb",
             "Imagine the panorama around you after your next action: {panorama}.",
             "RGB panorama at the next step", True),
        Task("next_pano_depth", _STEP_INPUTS, "next_pano_depth",
             "Imagine the depth of the panorama around you after your next action: {panorama}.",
             "encoded depth panorama at the next step", True),
    )
}
REASONING_TASK = Task("instruction_reasoning", ("frames",), "instruction",
                      "What instruction were you following?",
                      "the instruction, from N frames sampled over the whole path", False)
ALL_TASKS = (*STEP_TASKS, REASONING_TASK.name)


def _images(n: int) -> str:
    return " ".join([IMAGE_TOKEN] * n)


def step_prompt(task: Task, instruction: str | None, history_frames: int, future_actions: int,
                panorama_format: str = "cubemap") -> str:
    """The prompt of a per-step task; ``instruction=None`` gives the variant without the instruction."""
    parts = ["You are a navigation agent in an indoor environment."]
    if instruction is not None:
        parts.append(f'Your instruction is: "{instruction.strip()}"')
    if history_frames:
        parts.append(f"These are {history_frames} frames from your past observations: {_images(history_frames)}.")
    parts.append(f"This is your current view: {IMAGE_TOKEN}.")
    parts.append(task.question.format(k=future_actions, panorama=PANORAMA_WORDS[panorama_format]))
    return " ".join(parts)


def reasoning_prompt(num_frames: int) -> str:
    """The prompt of the per-episode instruction-reasoning task."""
    return (f"You are a navigation agent in an indoor environment. These {num_frames} frames show the path you "
            f"walked, in order: {_images(num_frames)}. {REASONING_TASK.question}")


def step_prompts(tasks: list[str], instruction: str, history_frames: int, future_actions: int,
                 with_instruction: str, panorama_format: str = "cubemap") -> list[dict]:
    """Prompts for every enabled per-step task: ``[{task, with_instruction, text}]``.

    with_instruction: "with", "without" or "both"; a task that needs the instruction (action prediction)
    always gets it.
    """
    prompts = []
    for name in tasks:
        task = STEP_TASKS.get(name)
        if task is None:
            continue
        variants = {"with": [True], "without": [False], "both": [True, False]}[with_instruction]
        if not task.has_variant_without_instruction:
            variants = [True]
        for flag in variants:
            text = step_prompt(task, instruction if flag else None, history_frames, future_actions,
                               panorama_format)
            prompts.append({"task": name, "with_instruction": flag, "text": text})
    return prompts
