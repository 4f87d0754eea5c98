"""Prompts of the training tasks, which columns are each task's input and target, and the conversations.

The recipe's ``prompts`` section holds each task's templates (``recipe.PromptsConfig``; placeholders in
``recipe.STEP_PLACEHOLDERS`` and the sets beside it); this module fills them in. Every prompt marks each input
image with ``prompts.image_token`` (``<image>``), in the order of the task's input columns (history frames,
oldest first, then the current frame), so a trainer swaps in its own image token. A conversation is the LLaVA
form ``[{"from": "human", "value": prompt}, {"from": "gpt", "value": answer}]``; an image target's answer is an
image token per target image, in the order of the target column.
"""
from __future__ import annotations

from dataclasses import dataclass

from .recipe import PromptsConfig


@dataclass(frozen=True)
class Task:
    """A training task: the columns it reads and the column that is its target."""

    name: str
    inputs: tuple[str, ...]
    target: str
    description: str
    has_variant_without_instruction: bool

    def to_info(self) -> dict:
        return {"inputs": list(self.inputs), "target": self.target, "description": self.description}


_STEP_INPUTS = ("history", "rgb")
PANORAMA_WORDS = {"cubemap": "the four 90-degree views to your left, front, right and back",
                  "equirect": "one 360-degree equirectangular image centred on your heading"}

STEP_TASKS = {
    task.name: task for task in (
        Task("action", _STEP_INPUTS, "actions_text", "the next K merged actions in words", False),
        Task("pano_rgb", _STEP_INPUTS, "pano_rgb", "RGB panorama at this step", True),
        Task("pano_depth", _STEP_INPUTS, "pano_depth", "encoded depth panorama at this step", True),
        Task("next_pano_rgb", _STEP_INPUTS, "next_pano_rgb", "RGB panorama at the next step", True),
        Task("next_pano_depth", _STEP_INPUTS, "next_pano_depth", "encoded depth panorama at the next step", True),
    )
}
REASONING_TASK = Task("instruction_reasoning", ("frames",), "instruction",
                      "the instruction, from N frames sampled over the whole path", False)
ALL_TASKS = (*STEP_TASKS, REASONING_TASK.name)
_VARIANTS = {"with": (True,), "without": (False,), "both": (True, False)}


def _images(config: PromptsConfig, n: int) -> str:
    return " ".join([config.image_token] * n)


def step_variants(tasks, with_instruction: str) -> list[tuple[str, bool]]:
    """``(task, with the instruction)`` of every enabled per-step task's prompt, in the order of ``tasks``;
    ``with_instruction`` "with", "without" or "both"; a task that needs the instruction always gets it."""
    return [(name, flag) for name in tasks if name in STEP_TASKS
            for flag in (_VARIANTS[with_instruction] if STEP_TASKS[name].has_variant_without_instruction
                         else (True,))]


def step_prompt(config: PromptsConfig, task: str, instruction: str | None, history_frames: int,
                future_actions: int, panorama_format: str = "cubemap") -> str:
    """The prompt of a per-step task from ``config``'s templates; ``instruction=None`` gives the variant
    without the instruction."""
    section = getattr(config, task)
    history_images = _images(config, history_frames)
    history = config.history.format(history_images=history_images, num_history=history_frames) \
        if history_frames else ""
    template = section.template if instruction is not None else section.without_instruction
    return template.format(history=history, history_images=history_images, current_image=config.image_token,
                           instruction="" if instruction is None else instruction.strip(), K=future_actions,
                           panorama_words=PANORAMA_WORDS[panorama_format])


def answer(config: PromptsConfig, task: str, target: str, future_actions: int,
           panorama_format: str = "cubemap") -> str:
    """The agent's turn of ``task``: its answer template with ``{answer}`` = ``target`` (text)."""
    return getattr(config, task).answer.format(answer=target, K=future_actions,
                                               panorama_words=PANORAMA_WORDS[panorama_format])


def image_answer(config: PromptsConfig, num_images: int) -> str:
    """The ``{answer}`` of an image target: one image token per target image."""
    return _images(config, num_images)


def reasoning_prompt(config: PromptsConfig, num_frames: int) -> str:
    """The prompt of the per-episode instruction-reasoning task."""
    return config.instruction_reasoning.template.format(frame_images=_images(config, num_frames),
                                                        num_frames=num_frames)


def step_prompts(tasks, config: PromptsConfig, instruction: str, history_frames: int, future_actions: int,
                 panorama_format: str = "cubemap") -> list[dict]:
    """Prompts for every enabled per-step task and variant (``step_variants``): ``[{task, with_instruction,
    text}]``."""
    return [{"task": name, "with_instruction": flag,
             "text": step_prompt(config, name, instruction if flag else None, history_frames, future_actions,
                                 panorama_format)}
            for name, flag in step_variants(tasks, config.with_instruction)]


def conversation_column(task: str, with_instruction: bool = True) -> str:
    """The column of ``task``'s conversations: ``conversations_<task>``, ``..._no_instruction`` for the
    variant without the instruction."""
    return f"conversations_{task}" + ("" if with_instruction else "_no_instruction")


def conversation(prompt: str, reply: str) -> list[dict]:
    """One exchange in the LLaVA form."""
    return [{"from": "human", "value": prompt}, {"from": "gpt", "value": reply}]
