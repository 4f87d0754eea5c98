"""The YAML recipe: one file describes a whole dataset; it loads into frozen, validated dataclasses.

    recipe = load_recipe("recipes/demo.yaml")
    recipe.camera.hfov_deg, recipe.depth.encoding, recipe.output.dir   # every default filled in
    recipe.to_dict()                                                    # JSON-able, for meta/info.json
    recipe_hash(recipe)                                                 # sha256 hex of what changes content

Validation is generic: it walks the dataclass field types (bool, int, float, str, Literal, ``tuple[X, ...]``,
``X | Y``, nested sections) and the few rules each field carries (see ``setting``), and reports every problem
at once in a ``RecipeError``, one ``<file>: <dotted.path>: <message>`` line each. Paths in a recipe are
relative to the recipe's folder; ``~`` is expanded. The sections are the configs the stages take
(``recipe.depth`` for ``depth.DepthEncoding.from_config``, ``recipe.actions`` for merging, ``recipe.recovery``
for rollouts), so each setting's default, bound and key path is declared here once. Other files use the same
machinery: ``read_yaml`` and ``section_from_dict`` (ablation specs, ``ablate.AblationSpec``).

Why not pydantic (measured with pydantic 2.13.4 on a faithful prototype of this schema: extra="forbid", strict
types, the same rules): it takes 365 code lines against this module's 485 for the schema and the validator
(loading, overrides and the hash are shared; it would still need about 25 more for the overrides' key check
and the hash's content flags), but 99 of them turn pydantic's errors back into these messages (error-type
table, every bound of a field, union members merged, "did you mean", rule errors located below the field) and
depend on pydantic's error types and location tags. On the 84 bad recipes of tests/test_recipe.py and
tests/test_bad_input.py it gives the same key paths for 83 and the same text for 73 (the others say "got 0"
for "got 0.0", "a list" for "a list or null"); the one it misses is a cross-field rule (depth.dmin < dmax)
that pydantic skips when another key of the same section is bad, so not every problem is reported at once.
Importing it takes 441 ms of CPU against 229 ms (median of 5 fresh interpreters, dataforge's package and
PyYAML included in both), and it adds a compiled dependency. So the in-house validator stays.
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import hashlib
import json
import math
import operator
import os
import re
import string
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple, NewType, Union

import yaml

from .errors import InputError

# ---------------------------------------------------------------- value types beyond the builtins

PathValue = NewType("PathValue", Path)  # a string in YAML, resolved against the recipe's folder
ByteSize = NewType("ByteSize", int)  # bytes: an integer or a string such as "256MB" or "1GiB"
CustomReader = NewType("CustomReader", str)  # "package.module:function" returning episodes
JSONMapping = NewType("JSONMapping", dict)  # free-form mapping of JSON values (str keys)

ReaderFormat = Union[Literal["r2r_ce", "rxr_ce", "jsonl", "synthetic"], CustomReader]
Language = Literal["en-US", "en-IN", "hi-IN", "te-IN"]
Role = Literal["guide", "follower"]
# Episode fields a build can carry as columns (Episode.extra; declared as columns in samples.EXTRA_FEATURES).
ExtraColumn = Literal["role", "language", "instruction_id", "annotator_id", "edit_distance", "timed_instruction",
                      "instruction_tokens", "geodesic_distance"]
Task = Literal["action", "pano_rgb", "pano_depth", "next_pano_rgb", "next_pano_depth", "instruction_reasoning"]
Axis = Literal["y", "z"]
Codec = Literal["jpeg", "png", "webp"]
Deviation = Literal["wrong_turn", "skipped_turn", "extra_forward"]
Granularity = Literal["merged", "primitive"]  # observations at merged steps, or after every primitive action

MP3D_FORMATS = ("r2r_ce", "rxr_ce")  # Matterport3D meshes, which are Z-up
RXR_LANGUAGES: tuple[str, ...] = typing.get_args(Language)
EXTRA_COLUMNS: tuple[str, ...] = typing.get_args(ExtraColumn)
# What each built-in reader puts in Episode.extra (the synthetic episodes are R2R-CE files); jsonl and custom
# readers may carry any of them.
READER_COLUMNS = {"r2r_ce": ("instruction_tokens", "geodesic_distance"),
                  "synthetic": ("instruction_tokens", "geodesic_distance"),
                  "rxr_ce": EXTRA_COLUMNS}
# Kept by default: RxR's small per-instruction fields; the lists (timed_instruction, instruction_tokens) only
# when asked, since each row would repeat them.
RXR_DEFAULT_COLUMNS = ("role", "language", "instruction_id", "annotator_id", "edit_distance")
TASKS: tuple[str, ...] = typing.get_args(Task)
DEVIATIONS: tuple[str, ...] = typing.get_args(Deviation)
PANORAMA_TASKS = ("pano_rgb", "pano_depth", "next_pano_rgb", "next_pano_depth")

_CUSTOM_READER = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*$")
PLAIN_NAME = (re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$"), "a plain name (letters, digits, '.', '_', '-')")
_SIZE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*([A-Za-z]*)\s*$")
_SIZE_UNITS = {"": 1, "b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12,
               "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}


def parse_size(value: int | str) -> int:
    """Bytes in ``value``: an int, or a number with a unit B, kB, MB, GB, TB (powers of 1000) or KiB, MiB, GiB,
    TiB (powers of 1024), case-insensitive: ``parse_size("256MB") == 256_000_000``. Raises ValueError."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    match = _SIZE.match(value) if isinstance(value, str) else None
    if not match or match.group(2).lower() not in _SIZE_UNITS:
        raise ValueError(f"cannot read {value!r} as a size; use a whole number of bytes or a number with a unit "
                         "(B, kB, MB, GB, TB, KiB, MiB, GiB, TiB), e.g. '256MB'")
    return round(float(match.group(1)) * _SIZE_UNITS[match.group(2).lower()])


# ---------------------------------------------------------------- problems

class Problem(NamedTuple):
    path: str  # dotted path into the recipe, e.g. "inputs.languages[2]"; "" for the whole file
    message: str


class RecipeError(InputError):
    """Every problem found in one recipe. ``str(err)`` has one ``<file>: <path>: <message>`` line per problem;
    ``err.problems`` lists them; ``err.field`` / ``err.message`` are the first one's."""

    def __init__(self, file: object, problems: Iterable[tuple[str, str]]):
        self.problems = tuple(Problem(*p) for p in problems)
        super().__init__(file, self.problems[0].path, self.problems[0].message)

    def lines(self) -> list[str]:
        """One line per problem (a key or value with a line break in it is shown escaped)."""
        return ["\\n".join(": ".join(part for part in (self.file, p.path, p.message) if part).splitlines())
                for p in self.problems]

    def __str__(self) -> str:
        return "\n".join(self.lines())

    def __reduce__(self):
        return RecipeError, (self.file, self.problems)


# ---------------------------------------------------------------- field rules

def setting(default: Any = dataclasses.MISSING, *, factory: Callable[[], Any] | None = None, ge=None, gt=None,
            le=None, lt=None, pattern: tuple[re.Pattern, str] | None = None, min_items: int | None = None,
            unique: bool = False, canonical: bool = False, required: bool = False,
            required_unless: tuple[str, tuple] | None = None, only: tuple[str, tuple] | None = None,
            auto: Callable[[dict, "_Context"], Any] | None = None,
            check: Callable[[Any, dict, "_Context"], Iterable] | None = None, content: bool = True):
    """A dataclass field plus the rules the loader applies to it.

    ge/gt/le/lt: number bounds. pattern: (regex, what it means) for strings. min_items / unique: for lists;
    canonical: sort a list of Literal values into the Literal's order. required: must be given.
    required_unless=(sibling, values): must be given unless the sibling field has one of ``values``.
    only=(sibling, values): may be given only when the sibling has one of ``values``; None otherwise.
    auto(siblings, ctx): the default when absent or null, computed once explicit values are known; an auto that
    returns None keeps the declared default (which is also what a section built directly in Python holds).
    check(value, siblings, ctx): yields messages, or (path suffix, message) pairs, for cross-field rules.
    content=False: the field does not change the built data, so ``recipe_hash`` ignores it.
    """
    rules = {k: v for k, v in dict(ge=ge, gt=gt, le=le, lt=lt, pattern=pattern, min_items=min_items,
                                    unique=unique, canonical=canonical, required=required,
                                    required_unless=required_unless, only=only, auto=auto, check=check).items()
             if v is not None and v is not False}
    rules["content"] = content
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=rules)
    return dataclasses.field(default=default, metadata=rules)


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


def _default_up_axis(siblings, ctx):
    if siblings.get("format") in MP3D_FORMATS:
        return "z"
    synthetic = siblings.get("synthetic")
    return synthetic.values["up_axis"] if isinstance(synthetic, _Draft) else "y"


def _on_rxr_ce(value):
    """An ``auto`` default: ``value`` for RxR-CE episodes, the field's declared default otherwise."""
    return lambda siblings, ctx: value if ctx.lookup("inputs.format") == "rxr_ce" else None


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
    max_episode_bytes and max_episode_file_bytes, far above real data (R2R-CE val_seen's longest instruction
    is 479 characters, its largest episode 2.2 kB, its largest ground-truth entry 5.2 kB); a 10 MB
    instruction took 10 GB to build before these caps."""

    instruction_chars: int = 50_000  # one instruction's text
    episode_bytes: int = 16_000_000  # one episode's JSON text: a record, a ground-truth entry, a JSONL line
    file_bytes: int = 16_000_000_000  # one episode or ground-truth file, inflated


DEFAULT_SIZE_CAPS = SizeCaps()


class Section:
    """Base of the recipe's frozen dataclasses."""

    def to_dict(self) -> dict:
        """Plain JSON-able dict of every field (paths as strings, tuples as lists)."""
        return _plain(self)


@dataclass(frozen=True, kw_only=True)
class SyntheticConfig(Section):
    seed: int = setting(0, ge=0, le=MAX_SEED)
    episodes: int = setting(24, ge=1, le=100_000)
    up_axis: Axis = setting("y")  # the axis the procedural house is generated with


@dataclass(frozen=True, kw_only=True)
class InputsConfig(Section):
    format: ReaderFormat = setting(required=True)
    path: PathValue | None = setting(None, required_unless=("format", ("synthetic",)))
    split: str | None = setting(None, auto=lambda s, ctx: "demo" if s.get("format") == "synthetic" else "val_seen")
    # several splits in one build (each its own Hugging Face split); when given, ``split`` is not read
    splits: tuple[str, ...] | None = setting(None, min_items=1, unique=True)
    role: Literal["guide", "follower", "*"] | tuple[Role, ...] | None = setting(
        None, only=("format", ("rxr_ce",)), min_items=1, unique=True, auto=lambda s, ctx: "guide")
    languages: tuple[Language, ...] | None = setting(None, only=("format", ("rxr_ce",)), min_items=1,
                                                     unique=True, canonical=True, auto=lambda s, ctx: RXR_LANGUAGES)
    scenes_root: PathValue | None = setting(None)
    up_axis: Axis | None = setting(None, auto=_default_up_axis)
    limit: int | None = setting(None, ge=1)
    episode_ids: tuple[int | str, ...] | None = setting(None, min_items=1, unique=True)
    synthetic: SyntheticConfig | None = setting(None, only=("format", ("synthetic",)))
    extra_columns: tuple[ExtraColumn, ...] | None = setting(
        None, unique=True, canonical=True, check=_columns_the_reader_has,
        auto=lambda s, ctx: RXR_DEFAULT_COLUMNS if s.get("format") == "rxr_ce" else ())
    # size caps of the built-in readers (SizeCaps); a build that passes them writes the same data whatever they are
    max_instruction_chars: int = setting(DEFAULT_SIZE_CAPS.instruction_chars, ge=1, le=10**8, content=False)
    max_episode_bytes: ByteSize = setting(DEFAULT_SIZE_CAPS.episode_bytes, ge=1000, le=10**10, content=False)
    max_episode_file_bytes: ByteSize = setting(DEFAULT_SIZE_CAPS.file_bytes, ge=1000, le=10**14, content=False)

    @property
    def split_names(self) -> tuple[str, ...]:
        """The episode splits the build reads, in this order: ``splits``, or the one ``split``."""
        return self.splits or (self.split,)

    @property
    def size_caps(self) -> SizeCaps:
        return SizeCaps(self.max_instruction_chars, self.max_episode_bytes, self.max_episode_file_bytes)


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
    hfov_deg: float = setting(90.0, gt=0, lt=180)
    width: int = setting(224, ge=8, le=MAX_IMAGE_PX)
    height: int = setting(224, ge=8, le=MAX_IMAGE_PX)
    sensor_height_m: float = setting(1.25, gt=0)
    pitch_deg: float = setting(0.0, ge=-90, le=90)  # mounted pitch, positive up; looks add to it

    def pinhole(self):
        """The ``geometry.Camera`` of these intrinsics."""
        from .geometry import Camera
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
    dmin: float = setting(0.1, gt=0, check=_less_than("dmax"))
    dmax: float = setting(10.0, gt=0)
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


@dataclass(frozen=True, kw_only=True)
class OutputConfig(Section):
    dir: PathValue | None = setting(None, content=False,
                                    auto=lambda s, ctx: Path(ctx.base_dir, "build", ctx.lookup("name") or "recipe"))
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
    output: OutputConfig = setting(factory=OutputConfig)
    workers: int = setting(1, ge=1, content=False)
    executor: Literal["local", "ray"] = setting("local", content=False)
    on_error: Literal["stop", "skip"] = setting("stop")
    progress: bool = setting(True, content=False)
    # The file the recipe came from, for error messages; not part of the recipe itself.
    source: str = dataclasses.field(default="", compare=False, repr=False, metadata={"internal": True})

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

    def with_overrides(self, *, out: str | Path | None = None, workers: int | None = None,
                       limit: int | None = None, executor: str | None = None,
                       overrides: Mapping[str, Any] | None = None) -> Recipe:
        """A validated copy with command-line values (None keeps the recipe's; ``out`` is relative to the
        current folder) and dotted ``overrides`` such as {"depth.encoding": "linear"}."""
        wanted = {"output.dir": out, "workers": workers, "inputs.limit": limit, "executor": executor,
                  **(overrides or {})}
        overrides = {k: (str(v) if isinstance(v, Path) else v) for k, v in wanted.items() if v is not None}
        if not overrides:
            return self
        data = apply_overrides(self.to_dict(), overrides, source=self.source)
        return recipe_from_dict(data, Path.cwd(), source=self.source)


# ---------------------------------------------------------------- loading

class _Draft(NamedTuple):
    """A section being validated: its class and the values found so far."""
    cls: type
    values: dict


_INVALID = object()  # marks a value that already produced a problem


class _Context:
    def __init__(self, root: type, base_dir: Path, default_name: str):
        self.root_cls = root  # the section type at the top of the file: Recipe, or another (an ablation spec)
        self.base_dir = base_dir
        self.default_name = default_name
        self.problems: list[Problem] = []
        self.root: dict = {}
        self.deferred: list[Callable[[], None]] = []  # auto defaults, run once explicit values are in
        self.checks: list[Callable[[], None]] = []  # cross-field rules, run last

    def report(self, path: str, message: str) -> None:
        self.problems.append(Problem(path, message))

    def lookup(self, dotted: str) -> Any:
        """A value anywhere in the file being validated, or None when absent or invalid."""
        node: Any = _Draft(self.root_cls, self.root)
        for part in dotted.split("."):
            node = node.values.get(part) if isinstance(node, _Draft) else None
        return None if node is _INVALID or isinstance(node, _Draft) else node


def load_recipe(path: str | os.PathLike, overrides: Mapping[str, Any] | None = None) -> Recipe:
    """Read and validate a recipe YAML file, after applying dotted ``overrides`` (see ``apply_overrides``).
    Raises RecipeError listing every problem."""
    source = str(path)
    data = read_yaml(path)
    if overrides:
        data = apply_overrides(_top_mapping(data, source), overrides, source=source)
    return recipe_from_dict(data, Path(path).expanduser().parent, source=source)


def read_yaml(path: str | os.PathLike, what: str = "recipe") -> Any:
    """The YAML file at ``path`` as plain Python, read as recipes are (duplicate keys refused, 1e-3 a number);
    RecipeError naming ``path`` (and the line and column) when it cannot be read or parsed; ``what`` names the
    kind of file in the message."""
    try:
        text = Path(path).expanduser().read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise RecipeError(str(path), [("", f"cannot read the {what}: {getattr(err, 'strerror', None) or err}")])
    return _parse_yaml(text, str(path))


def recipe_from_dict(data: Mapping[str, Any], base_dir: str | os.PathLike, source: str = "<recipe>") -> Recipe:
    """Validate a recipe already read into plain Python (YAML/JSON types); relative paths resolve against
    ``base_dir``; ``source`` names the file in messages and gives the default name (its stem)."""
    recipe = section_from_dict(Recipe, _top_mapping(data, source), base_dir, source)
    return dataclasses.replace(recipe, source=source)


def section_from_dict(cls: type, data: Mapping[str, Any], base_dir: str | os.PathLike, source: str):
    """Validate ``data`` into the section type ``cls`` (a Recipe, or a file of another kind declared with
    Section and ``setting``) by the rules above; relative paths resolve against ``base_dir``; ``source`` names
    the file in messages and gives the default name (its stem). Raises RecipeError listing every problem."""
    default_name = Path(source).stem if not source.startswith("<") else "recipe"
    ctx = _Context(cls, Path(os.path.abspath(Path(base_dir).expanduser())), default_name)
    draft = _section(cls, data, "", ctx, values=ctx.root)
    for resolve in ctx.deferred:  # resolving a section may queue more; the loop picks them up
        resolve()
    for check in ctx.checks:
        check()
    if ctx.problems:
        raise RecipeError(source, ctx.problems)
    return _build(draft)


def recipe_hash(recipe: Recipe) -> str:
    """sha256 hex of the canonical JSON of ``recipe.to_dict()`` without the fields that do not change the
    built data (output.dir, workers, executor, progress)."""
    text = json.dumps(_plain(recipe, content_only=True), sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def apply_overrides(data: Mapping[str, Any], overrides: Mapping[str, Any], source: str = "<overrides>") -> dict:
    """A deep copy of recipe ``data`` with ``{"panorama.format": "equirect", ...}`` set; missing sections are
    created. Each dotted path must name a recipe field (anything below a free-form mapping such as
    renderer.settings is allowed); otherwise RecipeError. Values are validated later by recipe_from_dict."""
    result = copy.deepcopy(dict(data))
    problems = []
    for key, value in overrides.items():
        problem = _set_dotted(result, str(key), copy.deepcopy(value))
        if problem:
            problems.append(problem)
    if problems:
        raise RecipeError(source, problems)
    return result


def _set_dotted(data: dict, key: str, value: Any) -> Problem | None:
    parts = key.split(".")
    problem = _schema_problem(parts)
    if problem:
        return problem
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            return Problem(".".join(parts[:i + 1]), f"expected a mapping in the recipe, got {_got(child)}")
        node = child
    node[parts[-1]] = value
    return None


def _schema_problem(parts: list[str]) -> Problem | None:
    """Why dotted ``parts`` name no recipe field, or None when they do."""
    if not all(parts):
        return Problem(".".join(parts), "empty part in a dotted path")
    hint: Any = Recipe
    for i, part in enumerate(parts):
        cls = _section_class(hint)
        if cls is None:
            if _strip_none(hint) is JSONMapping:
                return None  # free-form below this point
            return Problem(".".join(parts), f"{'.'.join(parts[:i])} holds a value, not a section")
        if part not in _field_names(cls):
            return Problem(".".join(parts[:i + 1]), _unknown_key_message(part, _field_names(cls), Recipe))
        hint = _hints(cls)[part]
    return None


def _parse_yaml(text: str, source: str) -> Any:
    try:
        return yaml.load(text, Loader=_RecipeLoader)
    except _YamlTooLarge as err:
        mark = err.problem_mark
        raise RecipeError(source, [(f"line {mark.line + 1}, column {mark.column + 1}", err.problem)]) from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise RecipeError(source, [(where, f"invalid YAML: {err.problem or err.context}")]) from None
    except yaml.YAMLError as err:
        raise RecipeError(source, [("", f"invalid YAML: {err}")]) from None


def _top_mapping(data: Any, source: str) -> Mapping:
    if data is None:
        raise RecipeError(source, [("", "the recipe is empty; it needs at least inputs.format")])
    if not isinstance(data, Mapping):
        raise RecipeError(source, [("", f"expected a mapping of recipe sections at the top level, got {_got(data)}")])
    return data


# A recipe is a few hundred values a few levels deep; these stop a small file from exhausting the machine
# (an alias bomb: 500 bytes of nested anchors expand to billions of values; a 100000-deep list: RecursionError).
MAX_YAML_DEPTH = 100  # nesting levels of mappings and lists
MAX_YAML_VALUES = 100_000  # values after expanding aliases, the way every reader of the data sees them


class _YamlTooLarge(yaml.MarkedYAMLError):
    """A YAML document over MAX_YAML_DEPTH or MAX_YAML_VALUES, refused before it is built."""


class _RecipeLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys, reads 1e-3 as a number (YAML 1.1 alone wants 1.0e-3), and refuses
    documents nested deeper than MAX_YAML_DEPTH or expanding (through aliases) to over MAX_YAML_VALUES values."""

    _depth = 0

    def fetch_flow_collection_start(self, token_class):
        # the scanner looks ahead through every open [ or { at a cost that grows with their number: stop it early
        if self.flow_level >= MAX_YAML_DEPTH:
            raise _too_deep(self.get_mark())
        super().fetch_flow_collection_start(token_class)

    def compose_node(self, parent, index):
        if self._depth >= MAX_YAML_DEPTH:
            raise _too_deep(self.peek_event().start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_document(self, node):
        _check_expanded_size(node)
        return super().construct_document(node)

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, typing.Hashable) and key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            if isinstance(key, typing.Hashable):
                seen.add(key)
        return super().construct_mapping(node, deep)


def _too_deep(mark: yaml.Mark) -> _YamlTooLarge:
    return _YamlTooLarge(problem=f"nested deeper than {MAX_YAML_DEPTH} levels (MAX_YAML_DEPTH)", problem_mark=mark)


def _check_expanded_size(root: yaml.Node) -> None:
    """Raise _YamlTooLarge, at the node that crosses the limit, when ``root`` expands to over MAX_YAML_VALUES
    values or an alias refers to a node that contains it. Each node is counted once (shared ones by their
    size), so this costs the size of the file, not of the expansion; the recursion is bounded by MAX_YAML_DEPTH."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def size(node: yaml.Node) -> int:
        if id(node) in sizes:
            return sizes[id(node)]
        if id(node) in open_nodes:
            raise _YamlTooLarge(problem="an alias refers to a node that contains it", problem_mark=node.start_mark)
        open_nodes.add(id(node))
        children = ([n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode)
                    else node.value if isinstance(node, yaml.SequenceNode) else [])
        total = 1 + sum(size(child) for child in children)
        if total > MAX_YAML_VALUES:
            raise _YamlTooLarge(problem=f"holds more than {MAX_YAML_VALUES} values once its aliases are expanded "
                                        "(MAX_YAML_VALUES)", problem_mark=node.start_mark)
        open_nodes.discard(id(node))
        sizes[id(node)] = total
        return total

    size(root)


_RecipeLoader.add_implicit_resolver("tag:yaml.org,2002:float",
                                    re.compile(r"^[-+]?(?:\d+\.?\d*|\.\d+)[eE][-+]?\d+$"), list("-+0123456789."))


# ---------------------------------------------------------------- the generic validator

@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


@functools.cache
def _fields(cls: type) -> tuple[dataclasses.Field, ...]:
    return tuple(f for f in dataclasses.fields(cls) if not f.metadata.get("internal"))


def _field_names(cls: type) -> list[str]:
    return [f.name for f in _fields(cls)]


def _union_args(hint: Any) -> tuple | None:
    return typing.get_args(hint) if typing.get_origin(hint) in (Union, types.UnionType) else None


def _strip_none(hint: Any) -> Any:
    """``X`` of ``X | None``; other hints unchanged."""
    args = _union_args(hint)
    if args and type(None) in args:
        rest = tuple(a for a in args if a is not type(None))
        return rest[0] if len(rest) == 1 else Union[rest]
    return hint


def _section_class(hint: Any) -> type | None:
    inner = _strip_none(hint)
    return inner if isinstance(inner, type) and dataclasses.is_dataclass(inner) else None


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _section(cls: type, data: Any, path: str, ctx: _Context, values: dict | None = None) -> Any:
    """Validate one section's mapping into a _Draft (or _INVALID); auto defaults and checks are queued."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        ctx.report(path, f"expected a mapping, got {_got(data)}")
        return _INVALID
    names = _field_names(cls)
    for key in data:
        if key not in names:
            ctx.report(_join(path, str(key)), _unknown_key_message(str(key), names, ctx.root_cls))
    values = {} if values is None else values
    for f in _fields(cls):
        _field(f, _hints(cls)[f.name], data, values, _join(path, f.name), ctx)
    return _Draft(cls, values)


def _field(f: dataclasses.Field, hint: Any, data: Mapping, values: dict, path: str, ctx: _Context) -> None:
    rules = f.metadata
    section = _section_class(hint)
    given = f.name in data and not (data[f.name] is None and (section or "auto" in rules))
    if given:
        values[f.name] = _constrained(_convert(hint, data[f.name], path, ctx), rules, hint, path, ctx)
    elif rules.get("required"):
        ctx.report(path, "required key is missing")
        values[f.name] = _INVALID
    elif "only" in rules or "auto" in rules:
        values[f.name] = None
        ctx.deferred.append(lambda: _resolve_absent(f, section, values, path, ctx))
    elif section is not None:
        values[f.name] = _section(section, {}, path, ctx)
    else:
        values[f.name] = f.default_factory() if f.default is dataclasses.MISSING else f.default
    ctx.checks.append(lambda: _check_field(f, given, values, path, ctx))


def _applies(rule: tuple[str, tuple], values: dict) -> bool | None:
    """Whether an only=/required_unless= rule's sibling has one of the listed values; None when unknown."""
    sibling, allowed = rule
    value = values.get(sibling)
    return None if value is _INVALID or value is None else value in allowed


def _resolve_absent(f: dataclasses.Field, section: type | None, values: dict, path: str, ctx: _Context) -> None:
    rules = f.metadata
    if "only" in rules and not _applies(rules["only"], values):
        values[f.name] = None
    elif section is not None:
        values[f.name] = _section(section, {}, path, ctx)
    elif "auto" in rules:
        value = rules["auto"](values, ctx)
        values[f.name] = f.default if value is None else value


def _check_field(f: dataclasses.Field, given: bool, values: dict, path: str, ctx: _Context) -> None:
    rules = f.metadata
    value = values[f.name]
    if given and value not in (None, _INVALID) and "only" in rules and _applies(rules["only"], values) is False:
        sibling, allowed = rules["only"]
        ctx.report(path, f"only valid with {_sibling_path(path, sibling)} {' or '.join(map(repr, allowed))}, "
                         f"not {values[sibling]!r}")
        return
    if value is None and "required_unless" in rules and _applies(rules["required_unless"], values) is False:
        sibling = rules["required_unless"][0]
        ctx.report(path, f"required key is missing (needed with {_sibling_path(path, sibling)} {values[sibling]!r})")
        return
    if value is _INVALID or value is None or "check" not in rules:
        return
    for item in rules["check"](value, values, ctx):
        suffix, message = item if isinstance(item, tuple) else ("", item)
        ctx.report(path + suffix, message)


def _sibling_path(path: str, sibling: str) -> str:
    return _join(path.rpartition(".")[0], sibling)


def _constrained(value: Any, rules: Mapping, hint: Any, path: str, ctx: _Context) -> Any:
    """``value`` after the field's bounds, pattern and list rules; _INVALID (reported) when it breaks one."""
    if value is _INVALID or value is None:
        return value
    message = _bounds_problem(value, rules) if isinstance(value, (int, float)) and not isinstance(value, bool) \
        else None
    if message is None and "pattern" in rules and isinstance(value, str) and not rules["pattern"][0].search(value):
        message = f"must be {rules['pattern'][1]}, got {value!r}"
    if message is None and isinstance(value, tuple):
        if len(value) < rules.get("min_items", 0):
            message = f"must list at least {rules['min_items']} item(s); leave it out or use null for the default"
        elif rules.get("unique"):
            repeats = [i for i, item in enumerate(value) if item in value[:i]]
            for i in repeats:
                ctx.report(f"{path}[{i}]", f"{value[i]!r} is listed twice")
            if repeats:
                return _INVALID
    if message is not None:
        ctx.report(path, message)
        return _INVALID
    if rules.get("canonical"):
        order = typing.get_args(typing.get_args(_strip_none(hint))[0])
        value = tuple(sorted(value, key=order.index))
    return value


_COMPARISONS = {"ge": (">=", operator.ge), "gt": (">", operator.gt), "le": ("<=", operator.le),
                "lt": ("<", operator.lt)}


def _bounds_problem(value: float, rules: Mapping) -> str | None:
    limits = [(*_COMPARISONS[key], rules[key]) for key in _COMPARISONS if key in rules]
    if all(compare(value, bound) for _, compare, bound in limits):
        return None
    return f"must be {' and '.join(f'{op} {bound}' for op, _, bound in limits)}, got {value}"


def _convert(hint: Any, value: Any, path: str, ctx: _Context) -> Any:
    """``value`` checked against (and converted to) type ``hint``; _INVALID after reporting a mismatch."""
    if _union_args(hint):
        return _convert_union(hint, value, path, ctx)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _section(hint, value, path, ctx)
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, (list, tuple)):
            return _mismatch(hint, value, path, ctx)
        items = [_convert(typing.get_args(hint)[0], item, f"{path}[{i}]", ctx) for i, item in enumerate(value)]
        return _INVALID if any(item is _INVALID for item in items) else tuple(items)
    if typing.get_origin(hint) is Literal:
        if _accepts(hint, value) and value in typing.get_args(hint):
            return value
        return _mismatch(hint, value, path, ctx)
    if not _accepts(hint, value):
        return _mismatch(hint, value, path, ctx)
    try:
        return _SCALARS[hint].convert(value, path, ctx)
    except ValueError as err:
        ctx.report(path, str(err))
        return _INVALID


def _convert_union(hint: Any, value: Any, path: str, ctx: _Context) -> Any:
    members = [m for m in _union_args(hint) if _accepts(m, value)]
    if len(members) == 1:  # one member fits the value's shape: its own, more precise messages apply
        return _convert(members[0], value, path, ctx)
    for member in members:
        before = len(ctx.problems)
        result = _convert(member, value, path, ctx)
        if len(ctx.problems) == before:
            return result
        del ctx.problems[before:]
    return _mismatch(hint, value, path, ctx)


def _accepts(hint: Any, value: Any) -> bool:
    """Whether ``value`` has the Python shape ``hint`` reads (before content checks)."""
    if _union_args(hint):
        return any(_accepts(m, value) for m in _union_args(hint))
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return isinstance(value, Mapping)
    if typing.get_origin(hint) is tuple:
        return isinstance(value, (list, tuple))
    if typing.get_origin(hint) is Literal:
        return any(type(value) is type(option) for option in typing.get_args(hint))
    kinds = _SCALARS[hint].kinds
    return isinstance(value, kinds) and (bool in kinds or not isinstance(value, bool))


def _mismatch(hint: Any, value: Any, path: str, ctx: _Context) -> Any:
    message = f"expected {_describe(hint)}, got {_got(value)}"
    options = [o for o in _literal_options(hint) if isinstance(o, str)]
    close = difflib.get_close_matches(value, options, n=1) if isinstance(value, str) else []
    ctx.report(path, message + (f"; did you mean {close[0]!r}?" if close else ""))
    return _INVALID


def _literal_options(hint: Any) -> list:
    if _union_args(hint):
        return [o for m in _union_args(hint) for o in _literal_options(m)]
    return list(typing.get_args(hint)) if typing.get_origin(hint) is Literal else []


def _describe(hint: Any) -> str:
    if _union_args(hint):
        parts = [_describe(m) for m in _union_args(hint)]
        return ", ".join(parts[:-1]) + " or " + parts[-1]
    if typing.get_origin(hint) is Literal:
        return "one of " + ", ".join(map(repr, typing.get_args(hint)))
    if typing.get_origin(hint) is tuple:
        return "a list"
    if dataclasses.is_dataclass(hint):
        return "a mapping"
    return _SCALARS[hint].description


def _got(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _unknown_key_message(key: str, names: list[str], root: type) -> str:
    close = difflib.get_close_matches(key, names, n=1)
    if close:
        return f"unknown key; did you mean {close[0]!r}?"
    paths = schema_paths(root)
    leaves = sorted({p.rsplit(".", 1)[-1] for p in paths})
    elsewhere = [p for p in paths if p.rsplit(".", 1)[-1] == key] or \
        [p for p in paths if p.rsplit(".", 1)[-1] in difflib.get_close_matches(key, leaves, n=1)]
    if elsewhere:
        return f"unknown key; did you mean {elsewhere[0]!r}?"
    return f"unknown key; expected one of: {', '.join(names)}"


@functools.cache
def schema_paths(root: type | None = None) -> tuple[str, ...]:
    """Every dotted key of the recipe format (or of the section type ``root``), sections included, in
    declaration order."""
    return _paths_below(root or Recipe, "")


def _paths_below(cls: type, prefix: str) -> tuple[str, ...]:
    paths: list[str] = []
    for f in _fields(cls):
        paths.append(_join(prefix, f.name))
        section = _section_class(_hints(cls)[f.name])
        if section is not None:
            paths.extend(_paths_below(section, paths[-1]))
    return tuple(paths)


def _to_float(value, path, ctx) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be a finite number, got {value}")
    return float(value)


def _to_path(value, path, ctx) -> Path:
    if not value.strip():
        raise ValueError("expected a path, got an empty string")
    return Path(os.path.abspath(ctx.base_dir / Path(value).expanduser()))


def _to_custom_reader(value, path, ctx) -> str:
    if not _CUSTOM_READER.match(value):
        raise ValueError(f"expected {_describe(ReaderFormat)}, got {value!r}")
    return value


def _to_json_mapping(value, path, ctx) -> dict:
    problems = list(_non_json(value, path))
    for where, what in problems:
        ctx.report(where, what)
    return _INVALID if problems else copy.deepcopy(dict(value))


def _non_json(value: Any, path: str):
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                yield _join(path, str(key)), "keys must be strings"
            else:
                yield from _non_json(item, _join(path, key))
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _non_json(item, f"{path}[{i}]")
    elif isinstance(value, float) and not math.isfinite(value):
        yield path, f"must be a finite number, got {value}"
    elif value is not None and not isinstance(value, (str, int, float, bool)):
        yield path, f"expected a plain value (string, number, true/false, null, list or mapping), got {_got(value)}"


class _Scalar(NamedTuple):
    kinds: tuple[type, ...]  # the Python types that YAML gives for it (a bool is none of int or float)
    description: str  # in "expected <description>, got ..."
    convert: Callable[[Any, str, _Context], Any]  # (value, path, ctx) -> value; ValueError is the message


def _same(value, path, ctx):
    return value


_SCALARS = {
    type(None): _Scalar((type(None),), "null", _same),
    bool: _Scalar((bool,), "true or false", _same),
    int: _Scalar((int,), "an integer", _same),
    float: _Scalar((int, float), "a number", _to_float),
    str: _Scalar((str,), "a string", _same),
    PathValue: _Scalar((str,), "a path", _to_path),
    ByteSize: _Scalar((int, str), "a size (bytes, or a string such as '256MB')", lambda v, p, c: parse_size(v)),
    CustomReader: _Scalar((str,), "a custom reader 'package.module:function'", _to_custom_reader),
    JSONMapping: _Scalar((Mapping,), "a mapping", _to_json_mapping),
}


def _build(value: Any) -> Any:
    if isinstance(value, _Draft):
        return value.cls(**{k: _build(v) for k, v in value.values.items()})
    return tuple(_build(v) for v in value) if isinstance(value, tuple) else value


def _plain(value: Any, content_only: bool = False) -> Any:
    """JSON-able copy of a section tree; ``content_only`` drops fields marked content=False."""
    if isinstance(value, Section):
        return {f.name: _plain(getattr(value, f.name), content_only) for f in _fields(type(value))
                if not (content_only and not f.metadata["content"])}
    if isinstance(value, (list, tuple)):
        return [_plain(v, content_only) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v, content_only) for k, v in value.items()}
    return str(value) if isinstance(value, Path) else value
