"""The recipe's sections: a frozen dataclass per section, each setting's default, bound and key path declared
once (``setting``), and ``Recipe`` at the top. The sections are the configs the stages take (``recipe.depth``
for ``depth.DepthEncoding.from_config``, ``recipe.actions`` for merging, ``recipe.recovery`` for rollouts)."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import string
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple, Union

from . import settings
from .settings import (PLAIN_NAME, ByteSize, CustomReader, Draft, JSONMapping, Location, PathValue, Section,
                       plain, section_from_dict, setting, top_mapping, with_dotted)

__all__ = ["ReaderFormat", "Language", "Role", "ExtraColumn", "Task", "Axis", "Codec", "Deviation",
           "Granularity", "MP3D_FORMATS", "RXR_LANGUAGES", "RXR_ROLES", "EXTRA_COLUMNS", "READER_COLUMNS",
           "RXR_DEFAULT_COLUMNS", "TASKS", "DEVIATIONS", "PANORAMA_TASKS", "default_equirect_height",
           "MAX_IMAGE_PX", "MAX_SEED", "MAX_FILE_BYTES", "SizeCaps", "DEFAULT_SIZE_CAPS", "SyntheticConfig",
           "InputsConfig", "WordingConfig", "ActionsConfig", "RendererConfig", "CameraConfig",
           "HistoryConfig", "PanoramaConfig", "DepthConfig", "ImagesConfig", "STEP_PLACEHOLDERS",
           "HISTORY_PLACEHOLDERS", "REASONING_PLACEHOLDERS", "ANSWER_PLACEHOLDERS", "ActionPromptConfig",
           "PanoRgbPromptConfig", "PanoDepthPromptConfig", "NextPanoRgbPromptConfig",
           "NextPanoDepthPromptConfig", "ReasoningPromptConfig", "PromptsConfig", "AgentConfig",
           "RecoveryConfig", "DaggerConfig", "OutputConfig", "Recipe", "recipe_from_dict", "recipe_hash",
           "apply_overrides", "schema_paths", "usable_cores", "SCENE_ID_AS_WRITTEN"]

ReaderFormat = Union[Literal["r2r_ce", "rxr_ce", "jsonl", "synthetic"], CustomReader]
Language = Literal["en-US", "en-IN", "hi-IN", "te-IN"]
Role = Literal["guide", "follower"]
# Episode fields a build can carry as columns (Episode.extra; declared as columns in samples.EXTRA_FEATURES).
ExtraColumn = Literal["role", "language", "instruction_id", "annotator_id", "edit_distance", "timed_instruction",
                      "instruction_tokens", "geodesic_distance", "scene_id_as_written"]
SCENE_ID_AS_WRITTEN = "scene_id_as_written"  # the extra column that planning fills in (the scene id as written)
Task = Literal["action", "pano_rgb", "pano_depth", "next_pano_rgb", "next_pano_depth", "instruction_reasoning"]
Axis = Literal["y", "z"]
Codec = Literal["jpeg", "png", "webp"]
Deviation = Literal["wrong_turn", "skipped_turn", "extra_forward"]
Granularity = Literal["merged", "primitive"]  # observations at merged steps, or after every primitive action
DaggerLabels = Literal["expert", "executed"]  # what labels a closed-loop rollout's poses (classic DAgger, StreamVLN)

MP3D_FORMATS = ("r2r_ce", "rxr_ce")  # Matterport3D meshes, which are Z-up
RXR_LANGUAGES: tuple[str, ...] = typing.get_args(Language)
RXR_ROLES: tuple[str, ...] = typing.get_args(Role)  # in the order "*" reads them (VLN-CE's annotation_roles)
EXTRA_COLUMNS: tuple[str, ...] = typing.get_args(ExtraColumn)
# What each built-in reader puts in Episode.extra (the synthetic episodes are R2R-CE files); jsonl and custom
# readers may carry any of them.
READER_COLUMNS = {"r2r_ce": ("instruction_tokens", "geodesic_distance", "scene_id_as_written"),
                  "synthetic": ("instruction_tokens", "geodesic_distance", "scene_id_as_written"),
                  "rxr_ce": EXTRA_COLUMNS}
# Kept by default: RxR's small per-instruction fields; the lists (timed_instruction, instruction_tokens) only
# when asked, since each row would repeat them.
RXR_DEFAULT_COLUMNS = ("role", "language", "instruction_id", "annotator_id", "edit_distance")
TASKS: tuple[str, ...] = typing.get_args(Task)
DEVIATIONS: tuple[str, ...] = typing.get_args(Deviation)
PANORAMA_TASKS = ("pano_rgb", "pano_depth", "next_pano_rgb", "next_pano_depth")


# ---------------------------------------------------------------- cross-field rules and defaults

def _template_check(placeholders: frozenset[str]):
    """A check that a str.format template uses exactly ``placeholders``, each as a plain ``{name}`` (with an
    optional conversion and format spec), and formats a sample amount, as step_text in the actions module does
    (the amount is a string of digits, e.g. "45"; the stop template gets none)."""
    def check(template, siblings, ctx):
        try:
            names = {name for _, name, _, _ in string.Formatter().parse(template) if name is not None}
        except ValueError as err:
            yield f"is not a valid template ({err}): {template!r}"
            return
        base = {name: re.split(r"[.\[]", name)[0] for name in names}  # "amount" of "amount[0]" or "amount.real"
        used = set(base.values())
        for name in sorted(used - placeholders):
            yield (f"placeholder {{{name}}} is not filled in; only {{amount}} is" if placeholders
                   else f"takes no placeholders, found {{{name}}}")
        for name in sorted(placeholders - used):
            yield f"must contain {{{name}}}, got {template!r}"
        for name in sorted(names - placeholders):
            if base[name] in placeholders:
                yield f"{{{name}}} looks inside the amount; write {{{base[name]}}}"
        if used == placeholders == names:
            try:
                template.format(**{name: "45" for name in placeholders})
            except (ValueError, TypeError) as err:
                yield f"is not a valid template ({err}): {template!r}"
    return check


def _less_than(sibling: str):
    def check(value, siblings, ctx):
        other = siblings.get(sibling)
        if isinstance(other, float) and value >= other:
            yield f"must be less than {sibling} ({other}), got {value}"
    return check


def _tasks_need_panorama(tasks, siblings, ctx):
    if ctx.lookup("panorama.enabled") is False:
        for i, task in enumerate(tasks):
            if task in PANORAMA_TASKS:
                yield f"[{i}]", f"task {task!r} needs panorama.enabled: true"


def _up_axis_of(siblings, ctx):
    if siblings.get("format") in MP3D_FORMATS:
        return "z"
    synthetic = siblings.get("synthetic")
    return synthetic.values["up_axis"] if isinstance(synthetic, Draft) else "y"


def _by_format(auto):
    """An ``auto`` default that depends on the episode format (``inputs.format``), recorded as such
    (``Recipe.format_defaults``; inspect shows them)."""
    return settings.following("inputs.format", auto)


_default_up_axis = _by_format(_up_axis_of)


def _on_rxr_ce(value):
    """An ``auto`` default: ``value`` for RxR-CE episodes (VLN-CE's RxR task config,
    habitat_extensions/config/rxr_vlnce_english_task.yaml), the field's declared default otherwise."""
    return _by_format(lambda siblings, ctx: value if ctx.lookup("inputs.format") == "rxr_ce" else None)


def _tilt_needs_looks(tilt, siblings, ctx):
    reader = ctx.lookup("inputs.format")
    if reader in ("r2r_ce", "synthetic"):
        yield (f"{reader} episodes have no LOOK_UP / LOOK_DOWN (R2R-CE's action space, VLN-CE vlnce_task.yaml); "
               "leave it out")


def _columns_the_reader_has(columns, siblings, ctx):
    offered = READER_COLUMNS.get(siblings.get("format"))
    for i, column in enumerate(columns):
        if offered is not None and column not in offered:
            yield f"[{i}]", f"{siblings['format']} episodes have no {column}; they have {', '.join(offered)}"


def _default_equirect_height(siblings, ctx):
    face_size = siblings.get("face_size")
    return default_equirect_height(face_size if isinstance(face_size, int) else PanoramaConfig.face_size)


def default_equirect_height(face_size: int) -> int:
    """The equirect height (pixels; the width is twice it) that ``panorama.equirect_height: null`` stands for:
    no coarser than any cube face pixel on the horizon. A face of ``face_size`` px and 90 degrees spans
    2 / face_size radians per pixel at its centre and 1 / face_size at its edge midpoints, its finest on the
    horizon; an equirect pixel spans pi / height radians, so height = ceil(pi * face_size) (704 for 224 px
    faces), at most MAX_IMAGE_PX. Measured on the demo house at 224 px, our equirect projected onto the faces
    agrees with the ray-cast faces within 10/255 on 98.4% of pixels; 2 x face_size (the faces' mean angle
    per pixel) 95.4%, 2.5 x 97.2%."""
    return min(math.ceil(math.pi * face_size), MAX_IMAGE_PX)


def _referenced_steps_have_rows(source, siblings, ctx):
    if source == "merged" and siblings.get("storage") == "reference" and ctx.lookup("step_rows") == "primitive":
        yield ("history.storage reference refers to merged steps' rows, and step_rows primitive names rows by "
               "frame; use source primitive (history of frames, read from table frames) or storage embed")


def _referenced_frames_kept(frames_table, siblings, ctx):
    if frames_table is False and ctx.lookup("history.storage") == "reference" \
            and ctx.lookup("history.source") == "primitive":
        yield ("history.storage reference with history.source primitive lists frames of table frames; "
               "leave it out or set it true")


def _default_tasks(siblings, ctx):
    with_panorama = ctx.lookup("panorama.enabled") is not False
    return tuple(t for t in TASKS if with_panorama or t not in PANORAMA_TASKS)


# ---------------------------------------------------------------- the sections

# Upper bounds where a larger value only exhausts the machine (a 100000 px panorama face is 112 GiB of pixels):
# refused when the recipe loads, before any work. The per-setting ones are written next to each setting.
MAX_IMAGE_PX = 4096  # any image edge: camera width/height, panorama face_size/equirect_height
MAX_SEED = 2**32 - 1  # numpy seeds are non-negative; 32 bits are plenty
MAX_FILE_BYTES = 10**10  # a shard or a row group: 10 GB, far over what Parquet readers handle well


class SizeCaps(NamedTuple):
    """How much of an episode file the built-in readers read before refusing it (one line naming the file and
    the field): inflated bytes count as a ``.gz`` file is read, so a small gzip that inflates to gigabytes is
    stopped at the cap, not held in memory. The defaults are those of inputs.max_instruction_chars,
    max_episode_bytes, max_episode_file_bytes and max_episode_actions, far above real data (R2R-CE val_seen's
    longest instruction is 479 characters, its largest episode 2.2 kB, its largest ground-truth entry 5.2 kB,
    its longest trajectory a few hundred primitive actions); a 10 MB instruction took 10 GB to build before
    these caps, and a ground-truth entry of a million turns (3 MB) ran unbounded."""

    instruction_chars: int = 50_000  # one instruction's text
    episode_bytes: int = 16_000_000  # one episode's JSON text: a record, a ground-truth entry, a JSONL line
    file_bytes: int = 16_000_000_000  # one episode or ground-truth file, inflated
    episode_actions: int = 20_000  # one episode's primitive actions (or JSONL poses), its STOP included


DEFAULT_SIZE_CAPS = SizeCaps()


@dataclass(frozen=True, kw_only=True)
class SyntheticConfig(Section):
    seed: int = setting(0, ge=0, le=MAX_SEED)
    episodes: int = setting(24, ge=1, le=100_000)
    up_axis: Axis = setting("y")  # the axis the procedural house is generated with


@dataclass(frozen=True, kw_only=True)
class InputsConfig(Section):
    format: ReaderFormat = setting(required=True)
    path: PathValue | None = setting(None, required_unless=("format", ("synthetic",)))
    split: str | None = setting(None, auto=_by_format(lambda s, ctx: "demo" if s.get("format") == "synthetic"
                                                     else "val_seen"))
    # several splits in one build (each its own Hugging Face split); when given, ``split`` is not read
    splits: tuple[str, ...] | None = setting(None, min_items=1, unique=True)
    # VLN-CE's "*" (alone or in a list: DATASET.ROLES, DATASET.LANGUAGES) is every role, every language
    role: Literal[Role, "*"] | tuple[Literal[Role, "*"], ...] | None = setting(
        None, only=("format", ("rxr_ce",)), min_items=1, unique=True, auto=_by_format(lambda s, ctx: "guide"),
        wildcard=("*", RXR_ROLES))
    languages: Literal["*"] | tuple[Literal[Language, "*"], ...] | None = setting(
        None, only=("format", ("rxr_ce",)), min_items=1, unique=True, canonical=True,
        auto=_by_format(lambda s, ctx: RXR_LANGUAGES), wildcard=("*", RXR_LANGUAGES))
    scenes_root: PathValue | None = setting(None)
    up_axis: Axis | None = setting(None, auto=_default_up_axis)
    limit: int | None = setting(None, ge=1)
    episode_ids: tuple[int | str, ...] | None = setting(None, min_items=1, unique=True)
    synthetic: SyntheticConfig | None = setting(None, only=("format", ("synthetic",)))
    extra_columns: tuple[ExtraColumn, ...] | None = setting(
        None, unique=True, canonical=True, check=_columns_the_reader_has,
        auto=_by_format(lambda s, ctx: RXR_DEFAULT_COLUMNS if s.get("format") == "rxr_ce" else ()))
    # size caps of the built-in readers (SizeCaps); a build that passes them writes the same data whatever they are
    max_instruction_chars: int = setting(DEFAULT_SIZE_CAPS.instruction_chars, ge=1, le=10**8, content=False)
    max_episode_bytes: ByteSize = setting(DEFAULT_SIZE_CAPS.episode_bytes, ge=1000, le=10**10, content=False)
    max_episode_file_bytes: ByteSize = setting(DEFAULT_SIZE_CAPS.file_bytes, ge=1000, le=10**14, content=False)
    max_episode_actions: int = setting(DEFAULT_SIZE_CAPS.episode_actions, ge=2, le=10**7, content=False)

    @property
    def split_names(self) -> tuple[str, ...]:
        """The episode splits the build reads, in this order: ``splits``, or the one ``split``."""
        return self.splits or (self.split,)

    @property
    def size_caps(self) -> SizeCaps:
        return SizeCaps(self.max_instruction_chars, self.max_episode_bytes, self.max_episode_file_bytes,
                        self.max_episode_actions)


@dataclass(frozen=True, kw_only=True)
class WordingConfig(Section):
    """str.format templates of a merged step; ``{amount}`` is centimetres (forward) or degrees (turns, looks).
    Reads like a mapping kind -> template: ``dict(wording)``, ``wording["left"]``."""

    forward: str = setting("move forward {amount} cm", check=_template_check(frozenset({"amount"})))
    left: str = setting("turn left {amount} degrees", check=_template_check(frozenset({"amount"})))
    right: str = setting("turn right {amount} degrees", check=_template_check(frozenset({"amount"})))
    look_up: str = setting("look up {amount} degrees", check=_template_check(frozenset({"amount"})))
    look_down: str = setting("look down {amount} degrees", check=_template_check(frozenset({"amount"})))
    stop: str = setting("stop", check=_template_check(frozenset()))

    def keys(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self))

    def __getitem__(self, kind: str) -> str:
        if kind not in self.keys():
            raise KeyError(kind)
        return getattr(self, kind)


@dataclass(frozen=True, kw_only=True)
class ActionsConfig(Section):
    forward_step_m: float = setting(0.25, gt=0)
    # RxR-CE turns and looks 30 degrees (TURN_ANGLE, TILT_ANGLE); R2R-CE and the rest turn 15 and have no looks.
    turn_step_deg: float | None = setting(15.0, gt=0, le=180, auto=_on_rxr_ce(30.0))  # null: the default
    tilt_step_deg: float | None = setting(None, gt=0, le=90, auto=_on_rxr_ce(30.0), check=_tilt_needs_looks)
    max_merge: int = setting(3, ge=1, le=100)
    wording: WordingConfig = setting(factory=WordingConfig)


@dataclass(frozen=True, kw_only=True)
class RendererConfig(Section):
    name: str = setting("raycast", pattern=(re.compile(r"\S"), "a renderer name"))
    settings: JSONMapping = setting(factory=dict)  # passed to the backend as keyword arguments


@dataclass(frozen=True, kw_only=True)
class CameraConfig(Section):
    """The monocular camera. The defaults are VLN-CE's R2R-CE RGB sensor (vlnce_task.yaml: 224 x 224, HFOV 90,
    1.25 m); RxR-CE episodes get its RxR one (rxr_vlnce_english_task.yaml: 640 x 480, HFOV 79, 0.88 m)."""

    hfov_deg: float | None = setting(90.0, gt=0, lt=180, auto=_on_rxr_ce(79.0))  # null: the default
    width: int | None = setting(224, ge=8, le=MAX_IMAGE_PX, auto=_on_rxr_ce(640))
    height: int | None = setting(224, ge=8, le=MAX_IMAGE_PX, auto=_on_rxr_ce(480))
    sensor_height_m: float | None = setting(1.25, gt=0, auto=_on_rxr_ce(0.88))
    pitch_deg: float = setting(0.0, ge=-90, le=90)  # mounted pitch, positive up; looks add to it
    # refuse (or, with on_error: skip, skip) an episode with a camera inside the scene's geometry or under its
    # floors (``worker.check_cameras``); false renders such poses as they are, for meshes the probe misreads
    refuse_inside_geometry: bool = setting(True)

    def pinhole(self):
        """The ``geometry.Camera`` of these intrinsics."""
        from ..geometry import Camera
        return Camera(self.width, self.height, self.hfov_deg)


@dataclass(frozen=True, kw_only=True)
class HistoryConfig(Section):
    """The history frames of a sample (``history_indices`` of module history): ``frames`` spread uniformly
    over the observations before it, which are the merged steps' (``source: merged``) or the frames after
    every primitive action (``source: primitive``; ``steps`` module docstring)."""

    frames: int = setting(8, ge=0, le=64)
    policy: Literal["pad", "repeat"] = setting("pad")
    storage: Literal["embed", "reference"] = setting("embed")
    source: Granularity = setting("merged", check=_referenced_steps_have_rows)


@dataclass(frozen=True, kw_only=True)
class PanoramaConfig(Section):
    enabled: bool = setting(True)
    format: Literal["cubemap", "equirect"] = setting("cubemap")
    face_size: int = setting(224, ge=8, le=MAX_IMAGE_PX)
    # width is twice the height; default default_equirect_height(face_size)
    equirect_height: int | None = setting(None, ge=8, le=MAX_IMAGE_PX, auto=_default_equirect_height)


@dataclass(frozen=True, kw_only=True)
class DepthConfig(Section):
    """How depth panoramas become images (``depth.DepthEncoding.from_config``). "turbo" is the default colormap:
    jet's successor, perceptually smoother and with no near-black ends, so it reads well and stays far from the
    black that marks no hit."""

    encoding: Literal["linear", "inverse", "log"] = setting("log")
    # RxR-CE's depth sensor spans 0.5 to 5 m (MIN_DEPTH, MAX_DEPTH of VLN-CE's RxR task config)
    dmin: float | None = setting(0.1, gt=0, check=_less_than("dmax"), auto=_on_rxr_ce(0.5))  # null: the default
    dmax: float | None = setting(10.0, gt=0, auto=_on_rxr_ce(5.0))
    colormap: Literal["turbo", "jet", "gray"] = setting("turbo")
    raw_mm: bool = setting(False)


@dataclass(frozen=True, kw_only=True)
class ImagesConfig(Section):
    codec: Codec = setting("jpeg")
    quality: int = setting(90, ge=1, le=100)
    depth_codec: Codec = setting("png")


# Placeholders of the prompt templates (``prompts`` module fills them in). A step task's template: the history
# sentence ``prompts.history`` (empty without history frames) or the history images alone, the current view's
# image, the instruction, K (future_actions) and the panorama in words; the history sentence: the images and
# their number; the reasoning task's: its frames' images and their number; every answer: the answer (the
# target as text, or an image token per target image), K and the panorama in words.
STEP_PLACEHOLDERS = frozenset({"history", "history_images", "current_image", "instruction", "K", "panorama_words"})
HISTORY_PLACEHOLDERS = frozenset({"history_images", "num_history"})
REASONING_PLACEHOLDERS = frozenset({"frame_images", "num_frames"})
ANSWER_PLACEHOLDERS = frozenset({"answer", "K", "panorama_words"})
_INTRO = "You are a navigation agent in an indoor environment. "
_WITH_INSTRUCTION = (_INTRO + 'Your instruction is: "{instruction}" {history}This is your current view: '
                     "{current_image}. ")
_WITHOUT_INSTRUCTION = _INTRO + "{history}This is your current view: {current_image}. "


def _prompt_check(allowed: frozenset[str], once: tuple[frozenset[str], ...] = ()):
    """A check that a prompt template is a str.format template using only ``allowed`` placeholders, each plain
    (``{name}``: no conversion, format spec, index or attribute), with exactly one of each group in ``once``
    (an image placeholder appears once, so the images and the tokens match)."""
    def check(template, siblings, ctx):
        try:
            fields = [(name, conversion, spec) for _, name, spec, conversion in string.Formatter().parse(template)
                      if name is not None]
        except ValueError as err:
            yield f"is not a valid template ({err}): {template!r}"
            return
        names = [name for name, _, _ in fields]
        for name in sorted(set(names) - allowed):
            yield (f"unknown placeholder {{{name}}}; the placeholders are "
                   + ", ".join(f"{{{p}}}" for p in sorted(allowed, key=str.lower)))
        for name, conversion, spec in fields:
            if name in allowed and (conversion or spec):
                yield f"write {{{name}}} plainly, without a conversion or format spec"
        for group in once:
            count = sum(name in group for name in names)
            if count != 1:
                options = " or ".join(f"{{{p}}}" for p in sorted(group))
                yield f"must contain {options} exactly once, found {count}"
    return check


def _step_prompt(name: str, question: str, without_instruction: bool) -> type:
    """The prompt section ``name`` (the module attribute that holds it, so that it pickles) of a per-step task
    whose built-in question is ``question``; the task has a variant without the instruction when
    ``without_instruction`` (its template may not name the instruction)."""
    images = (frozenset({"current_image"}), frozenset({"history", "history_images"}))
    fields = {"template": (str, setting(_WITH_INSTRUCTION + question, check=_prompt_check(STEP_PLACEHOLDERS, images))),
              "answer": (str, setting("{answer}", check=_prompt_check(ANSWER_PLACEHOLDERS)))}
    if without_instruction:
        fields["without_instruction"] = (str, setting(_WITHOUT_INSTRUCTION + question, check=_prompt_check(
            STEP_PLACEHOLDERS - {"instruction"}, images)))
    order = ("template", "without_instruction", "answer")
    cls = dataclasses.make_dataclass(name, [(key, *fields[key]) for key in order if key in fields],
                                     bases=(Section,), frozen=True, kw_only=True)
    cls.__module__ = __name__
    return cls


ActionPromptConfig = _step_prompt("ActionPromptConfig", "What are your next {K} actions?", False)
PanoRgbPromptConfig = _step_prompt("PanoRgbPromptConfig", "Imagine the panorama around you now: {panorama_words}.",
                                   True)
PanoDepthPromptConfig = _step_prompt("PanoDepthPromptConfig", "Imagine the depth of the panorama around you now: "
                                     "{panorama_words}.", True)
NextPanoRgbPromptConfig = _step_prompt("NextPanoRgbPromptConfig", "Imagine the panorama around you after your "
                                       "next action: {panorama_words}.", True)
NextPanoDepthPromptConfig = _step_prompt("NextPanoDepthPromptConfig", "Imagine the depth of the panorama around "
                                         "you after your next action: {panorama_words}.", True)


@dataclass(frozen=True, kw_only=True)
class ReasoningPromptConfig(Section):
    template: str = setting(_INTRO + "These {num_frames} frames show the path you walked, in order: {frame_images}. "
                            "What instruction were you following?",
                            check=_prompt_check(REASONING_PLACEHOLDERS, (frozenset({"frame_images"}),)))
    answer: str = setting("{answer}", check=_prompt_check(ANSWER_PLACEHOLDERS - {"K", "panorama_words"}))


@dataclass(frozen=True, kw_only=True)
class PromptsConfig(Section):
    """The prompt of each task: a template with named placeholders (``STEP_PLACEHOLDERS`` and the others above)
    for the human turn, an answer template for the agent's, and for the panorama tasks a template without the
    instruction; ``history`` is the sentence ``{history}`` stands for; ``image_token`` marks each image;
    ``conversations`` adds a column per task and variant in the LLaVA form [{from: human, value}, {from: gpt,
    value}]."""

    with_instruction: Literal["both", "with", "without"] = setting("both")
    conversations: bool = setting(False)
    image_token: str = setting("<image>", pattern=(re.compile(r"^\S+$"), "a token without spaces, e.g. '<image>'"))
    history: str = setting("These are {num_history} frames from your past observations: {history_images}. ",
                           check=_prompt_check(HISTORY_PLACEHOLDERS, (frozenset({"history_images"}),)))
    action: ActionPromptConfig = setting(factory=ActionPromptConfig)
    pano_rgb: PanoRgbPromptConfig = setting(factory=PanoRgbPromptConfig)
    pano_depth: PanoDepthPromptConfig = setting(factory=PanoDepthPromptConfig)
    next_pano_rgb: NextPanoRgbPromptConfig = setting(factory=NextPanoRgbPromptConfig)
    next_pano_depth: NextPanoDepthPromptConfig = setting(factory=NextPanoDepthPromptConfig)
    instruction_reasoning: ReasoningPromptConfig = setting(factory=ReasoningPromptConfig)


@dataclass(frozen=True, kw_only=True)
class AgentConfig(Section):
    """The agent's body for collision-aware recovery rollouts (``dataforge.recovery.motion``): a vertical
    cylinder of ``radius_m`` and ``height_m``, stepping up or down at most ``max_climb_m`` at once, that
    ``slide``s along what blocks it or stays put. The defaults are VLN-CE's R2R task config (0.1 m x 1.5 m,
    ``ALLOW_SLIDING: True``); RxR-CE episodes get its RxR one (0.18 m x 0.88 m, ``ALLOW_SLIDING: False``)."""

    radius_m: float | None = setting(0.1, gt=0, auto=_on_rxr_ce(0.18))  # null: the default
    height_m: float | None = setting(1.5, gt=0, auto=_on_rxr_ce(0.88))
    max_climb_m: float = setting(0.2, gt=0, check=_less_than("height_m"))
    slide: bool | None = setting(True, auto=_on_rxr_ce(False))  # null: the default


@dataclass(frozen=True, kw_only=True)
class RecoveryConfig(Section):
    """How recovery rollouts are made (``dataforge.recovery``).

    beta: probability per step of starting a deviation; deviations: the kinds to draw from; rollouts: per
    episode; seed: with the episode id and rollout index, seeds each rollout; max_steps: primitive actions a
    rollout may take, its STOP included; max_burst: longest deviation, steps; stop_radius_m: metres from the
    goal within which the oracle stops; agent: the body that moves.
    """

    enabled: bool = setting(False)
    keep_oracle: bool = setting(True)  # keep the reference episodes' rows next to the recovery rollouts
    beta: float = setting(0.2, ge=0, le=1)
    deviations: tuple[Deviation, ...] = setting(DEVIATIONS, min_items=1, unique=True, canonical=True)
    rollouts: int = setting(2, ge=1, le=100)
    seed: int = setting(0, ge=0, le=MAX_SEED)
    max_steps: int = setting(500, ge=1, le=10_000)
    max_burst: int = setting(2, ge=1, le=100)
    stop_radius_m: float = setting(0.5, gt=0)
    agent: AgentConfig = setting(factory=AgentConfig)


def _not_with_recovery(policy, siblings, ctx):
    if policy is not None and ctx.lookup("recovery.enabled") is True:
        yield "one build makes one kind of rollout: set recovery.enabled false here, and build recovery apart"


# a built-in or entry-point policy name, or "package.module:factory"
POLICY_NAME = (re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*(:[A-Za-z_][A-Za-z0-9_]*)?$"),
               "a policy name or 'package.module:factory'")


@dataclass(frozen=True, kw_only=True)
class DaggerConfig(Section):
    """Closed-loop rollouts driven by a policy mixed with the expert (``dataforge.dagger``); a recipe whose
    ``policy`` is set builds them (the DAgger guide in docs).

    policy: the factory (built-in expert, random, perturbed, replay; an entry point of dataforge.policies;
    "package.module:factory"), called once per worker as ``factory(worker_index, device, **policy_settings)``.
    round and p: the expert acts at a decision with probability beta = p^round (0 when p = 0), drawn from seed,
    the episode id and the round; expert_actions: primitives it takes per draw. intervene_after: policy actions
    in a row unlike the expert's after which the expert takes over for takeover_steps (null: never); stop_far_m:
    a policy STOP this far or farther from the goal hands over to the expert instead (null: the rollout ends
    there). max_steps: actions a rollout may take. labels: each pose labelled with the expert's next actions
    (expert, classic DAgger) or with the actions taken (executed, StreamVLN). Keep filters: keep_within_m (the
    end nearer the goal than this), max_path_ratio (path length at most this times the reference's); null:
    no filter; every rollout has its row in table rollouts either way. keep_oracle: also the episodes' own rows.
    success_distance_m: success and nDTW's threshold (VLN-CE's 3 m); stop_radius_m: the expert stops this near
    the goal; agent: the body that moves; batch_size: episodes a worker runs at once (the policy sees them in
    one call); policy_timeout_s: a reset or act call that takes longer fails the build; num_gpus: GPUs each
    Ray task asks for (executor ray).
    """

    policy: str | None = setting(None, pattern=POLICY_NAME, check=_not_with_recovery)
    policy_settings: JSONMapping = setting(factory=dict)
    device: str = setting("cpu", content=False)
    round: int = setting(0, ge=0, le=1000)
    p: float = setting(0.9, ge=0, le=1)
    seed: int = setting(0, ge=0, le=MAX_SEED)
    expert_actions: int = setting(1, ge=1, le=100)
    intervene_after: int | None = setting(12, ge=1)
    takeover_steps: int = setting(10, ge=1, le=10_000)
    stop_far_m: float | None = setting(3.0, gt=0)
    max_steps: int = setting(500, ge=1, le=10_000)
    labels: DaggerLabels = setting("expert")
    keep_within_m: float | None = setting(None, gt=0)
    max_path_ratio: float | None = setting(None, gt=0)
    keep_oracle: bool = setting(False)
    success_distance_m: float = setting(3.0, gt=0)
    stop_radius_m: float = setting(0.5, gt=0)
    agent: AgentConfig = setting(factory=AgentConfig)
    batch_size: int = setting(8, ge=1, le=4096, content=False)
    policy_timeout_s: float = setting(300.0, gt=0, content=False)
    num_gpus: float = setting(0.0, ge=0, content=False)

    @property
    def enabled(self) -> bool:
        return self.policy is not None


def _balance_weights(target, siblings, ctx):
    if isinstance(target, Mapping):
        if not target:
            yield "an empty mapping; give a weight per class, or uniform"
        kinds = WordingConfig().keys()  # the action kinds: a first action's classes
        for name, weight in target.items():
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not weight > 0:
                yield f".{name}", f"a weight must be a number > 0, got {weight!r}"
            # a class no row can have would leave the build unbalanced without a word
            if siblings.get("by") == "first_action" and name not in kinds:
                yield f".{name}", f"not an action kind; by first_action the classes are {', '.join(kinds)}"
            if siblings.get("by") == "merged_action" and not _is_merged_action(str(name), kinds):
                yield f".{name}", ("not a merged action; by merged_action a class is stop or a kind and its "
                                   "amount in cm or degrees, e.g. 'forward 75', 'left 45'")


def _is_merged_action(name: str, kinds: tuple[str, ...]) -> bool:
    kind, _, amount = name.partition(" ")
    if kind == "stop" or kind not in kinds:
        return name == "stop"
    try:
        return float(amount) > 0 and f"{float(amount):g}" == amount  # as dataforge.balance names the class
    except ValueError:
        return False


@dataclass(frozen=True, kw_only=True)
class RebalanceConfig(Section):
    """Action rebalancing of the step rows (``dataforge.balance``): by the kind of the first future action
    (``first_action``: forward, left, right, stop, ...) or the whole merged action (``merged_action``:
    "forward 75", "left 45", ..., "stop"), to ``target`` (uniform, or a weight per class such as {forward: 3.5,
    left: 2, right: 2, stop: 1.5}; a class it leaves out keeps its rows as they are), by duplicating rows
    (the largest class stays) or subsampling them (the smallest stays), drawn with ``seed``."""

    by: Literal["none", "first_action", "merged_action"] = setting("none")
    target: Literal["uniform"] | JSONMapping = setting("uniform", check=_balance_weights)
    method: Literal["duplicate", "subsample"] = setting("duplicate")
    seed: int = setting(0, ge=0, le=MAX_SEED)


@dataclass(frozen=True, kw_only=True)
class OutputConfig(Section):
    dir: Location | None = setting(None, content=False,
                                   auto=lambda s, ctx: Path(ctx.base_dir, "build", ctx.lookup("name") or "recipe"))
    # keyword arguments of pyarrow.fs.S3FileSystem for an s3:// dir (endpoint_override, region, ...)
    storage_options: JSONMapping = setting(factory=dict, content=False)
    shard_bytes: ByteSize = setting(256_000_000, gt=0, le=MAX_FILE_BYTES)
    row_group_bytes: ByteSize = setting(4_000_000, gt=0, le=MAX_FILE_BYTES)
    # table frames (one row per primitive observation); null: written when history or rows are primitive
    # (``Recipe.writes_frames_table``; kept null, so that an override of either keeps the default right)
    frames_table: bool | None = setting(None, check=_referenced_frames_kept)


@dataclass(frozen=True, kw_only=True)
class Recipe(Section):
    name: str | None = setting(None, pattern=PLAIN_NAME, auto=lambda s, ctx: ctx.default_name)
    # the dataset card's licence: a Hugging Face licence id; the sources' terms decide it (R2R-CE, RxR-CE and
    # MP3D are for research under their own terms: "other")
    license: str = setting("unknown", pattern=(re.compile(r"^[a-z0-9][a-z0-9.-]*$"), "a Hugging Face licence id"))
    inputs: InputsConfig = setting()
    actions: ActionsConfig = setting(factory=ActionsConfig)
    renderer: RendererConfig = setting(factory=RendererConfig)
    camera: CameraConfig = setting(factory=CameraConfig)
    history: HistoryConfig = setting(factory=HistoryConfig)
    future_actions: int = setting(3, ge=1, le=100)
    step_rows: Granularity = setting("merged")  # a step row at every merged step, or at every frame
    panorama: PanoramaConfig = setting(factory=PanoramaConfig)
    depth: DepthConfig = setting(factory=DepthConfig)
    images: ImagesConfig = setting(factory=ImagesConfig)
    tasks: tuple[Task, ...] | None = setting(None, min_items=1, unique=True, canonical=True, auto=_default_tasks,
                                             check=_tasks_need_panorama)
    prompts: PromptsConfig = setting(factory=PromptsConfig)
    recovery: RecoveryConfig = setting(factory=RecoveryConfig)
    dagger: DaggerConfig = setting(factory=DaggerConfig)
    rebalance: RebalanceConfig = setting(factory=RebalanceConfig)
    output: OutputConfig = setting(factory=OutputConfig)
    workers: int | Literal["auto"] = setting("auto", ge=1, content=False)  # auto: the usable cores
    executor: Literal["local", "ray"] = setting("local", content=False)
    on_error: Literal["stop", "skip"] = setting("stop")
    progress: bool = setting(True, content=False)
    # The file the recipe came from, for error messages; not part of the recipe itself.
    source: str = dataclasses.field(default="", compare=False, repr=False, metadata={"internal": True})
    # The settings the file left out that took the default of its episode format (``_by_format``), as dotted
    # paths; not part of the recipe itself either.
    format_defaults: tuple[str, ...] = dataclasses.field(default=(), compare=False, repr=False,
                                                         metadata={"internal": True})

    @property
    def worker_count(self) -> int:
        """``workers``, with auto the number of cores this process may run on (os.sched_getaffinity)."""
        return usable_cores() if self.workers == "auto" else self.workers

    @property
    def renders_frames(self) -> bool:
        """Whether the build renders the frame after every primitive action (not only the merged steps')."""
        return self._primitive or self.writes_frames_table

    @property
    def writes_frames_table(self) -> bool:
        """Whether the build writes table frames (``output.frames_table``; None: when history or rows are
        primitive)."""
        return self._primitive if self.output.frames_table is None else self.output.frames_table

    @property
    def _primitive(self) -> bool:
        return "primitive" in (self.history.source, self.step_rows)

    def with_overrides(self, *, out: str | Path | None = None, workers: int | str | None = None,
                       limit: int | None = None, executor: str | None = None,
                       overrides: Mapping[str, Any] | None = None) -> Recipe:
        """A validated copy with command-line values (None keeps the recipe's; ``out`` is relative to the
        current folder) and dotted ``overrides`` such as {"depth.encoding": "linear"} (a None there: the
        setting's default)."""
        wanted = {"output.dir": out, "workers": workers, "inputs.limit": limit, "executor": executor}
        overrides = {k: (str(v) if isinstance(v, Path) else v) for k, v in
                     [*((k, v) for k, v in wanted.items() if v is not None), *(overrides or {}).items()]}
        if not overrides:
            return self
        data = apply_overrides(self.to_dict(), overrides, source=self.source)
        recipe = recipe_from_dict(data, Path.cwd(), source=self.source)
        kept = [path for path in self.format_defaults if not any(settings.overlap(path, k) for k in overrides)]
        return dataclasses.replace(recipe, format_defaults=tuple(sorted({*kept, *recipe.format_defaults})))

    def format_default_values(self) -> dict[str, Any]:
        """{dotted path: value} of ``format_defaults``, the settings filled in for the episode format."""
        plain = self.to_dict()
        values = {}
        for path in self.format_defaults:
            node = plain
            for part in path.split("."):
                node = node[part]
            values[path] = node
        return values


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask: a container's or taskset's limit), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # no sched_getaffinity (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def recipe_from_dict(data: Mapping[str, Any], base_dir: str | os.PathLike, source: str = "<recipe>") -> Recipe:
    """Validate a recipe already read into plain Python (YAML/JSON types); relative paths resolve against
    ``base_dir``; ``source`` names the file in messages and gives the default name (its stem)."""
    filled: dict[str, str] = {}
    recipe = section_from_dict(Recipe, top_mapping(data, source), base_dir, source, filled)
    return dataclasses.replace(recipe, source=source, format_defaults=tuple(sorted(filled)))


def recipe_hash(recipe: Recipe) -> str:
    """sha256 hex of the canonical JSON of ``recipe.to_dict()`` without the fields that do not change the
    built data (output.dir, workers, executor, progress)."""
    text = json.dumps(plain(recipe, content_only=True), sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def apply_overrides(data: Mapping[str, Any], overrides: Mapping[str, Any], source: str = "<overrides>") -> dict:
    """A deep copy of recipe ``data`` with ``{"panorama.format": "equirect", ...}`` set; missing sections are
    created. Each dotted path must name a recipe field (anything below a free-form mapping such as
    renderer.settings is allowed); otherwise RecipeError. Values are validated later by recipe_from_dict."""
    return with_dotted(data, overrides, Recipe, source)


def schema_paths(root: type | None = None) -> tuple[str, ...]:
    """Every dotted key of the recipe format (or of the section type ``root``), sections included, in
    declaration order."""
    return settings.schema_paths(root or Recipe)
