"""What a built dataset holds, typed: ``DatasetDescription``, the content of meta/info.json.

The writer makes it from the recipe (``DatasetDescription.for_build``) and writes it; every reader (validate,
inspect, preview, the dataset card, exports) reads it back instead of looking keys up in the JSON:

    description = DatasetDescription.read("build/demo")
    description.tables["steps"].image_columns         # ("rgb", "history", "pano_rgb", ...)
    description.tasks["action"].target                # "actions_text"
    description.panorama.faces                        # ("left", "front", "right", "back")
    description.depth_encoding.dmax                   # metres

Columns are the features the writer declares (``samples.step_features``, ``reasoning_features``); whether a
column holds an image or a list of images is read off its Hugging Face feature, never listed.

meta/info.json is ``to_dict()`` as indented, key-sorted JSON, readable without dataforge:

    name, dataforge_version, recipe (the recipe as loaded), recipe_hash, content_hash (as in meta/manifest.json)
    counts       {shards, episodes, steps, reasoning}
    tables       {table: {path (glob relative to the dataset folder), features: {column: {dtype, hf, description}}}}
    tasks        {task: {inputs: [column], target: column, description, table (absent: "steps")}}
    panorama     {format, faces: [name per image], depth (what a depth pixel measures),
                  columns: [step columns holding one image per face, in the order of faces]}
    depth_encoding  see ``depth.DepthEncoding.to_dict`` (with the palette, so depth decodes without dataforge)
    conventions  {frame, quaternion, units}
    variant      {ablation, name, overrides}, only in a variant of ``dataforge ablate``
    recovery     {config, counts}, only when recovery trajectories were built
    dagger       {config, metrics}, only when closed-loop rollouts were built: the recipe's dagger section and
                 the metrics' means over every rollout (``dagger.metrics.summary``), policy calls and observations
    balance      {config, file, counts_before, counts_after}, only with ``rebalance.by`` (``dataforge.balance``)
    skipped_episodes  how many episodes ``on_error: skip`` left out (listed with the reason in
                 meta/manifest.json), only when some were
    libraries    {distribution: version} of the installed packages whose code makes the bytes (image codecs,
                 renderers, Parquet): the same recipe gives the same content hash with the same libraries
                 (absent in datasets of older versions: read as {})

The JSON sorts the features by name; a description made by ``for_build`` keeps the order the writer declared
(the Parquet schema's), and equality does not depend on that order.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

from .depth import DepthEncoding
from .errors import InputError
from .shards import HF_IMAGE, HF_IMAGES, Feature
from .storage import open_storage

INFO = "meta/info.json"
DEFAULT_TABLE = "steps"  # the Hugging Face config that ``load_dataset(<folder>)`` loads without a config name
STEPS_DIR = "data/steps"
REASONING_DIR = "data/reasoning"
FRAMES_DIR = "data/frames"  # table frames: one row per primitive observation (recipe.writes_frames_table)
ROLLOUTS_DIR = "data/rollouts"  # table rollouts: one row of closed-loop metrics per rollout (recipe.dagger)
PANORAMA_DEPTH = {"cubemap": "z-depth per face", "equirect": "euclidean range along each pixel's ray"}
EQUIRECT_FACES = ("equirect",)


@dataclass(frozen=True)
class FeatureInfo:
    """One column as recorded: its Arrow type as text (``str(pa.DataType)``), its Hugging Face feature (JSON
    form) and what it holds."""

    name: str
    dtype: str
    hf: Any
    description: str

    @classmethod
    def of(cls, feature: Feature) -> "FeatureInfo":
        return cls(feature.name, str(feature.arrow_type), feature.hf, feature.description)

    @property
    def is_image(self) -> bool:
        """One encoded image per row (``{"bytes", "path"}``)."""
        return self.hf == HF_IMAGE

    @property
    def is_image_list(self) -> bool:
        """A list of encoded images per row."""
        return self.hf == HF_IMAGES

    def to_dict(self) -> dict:
        return {"dtype": self.dtype, "hf": self.hf, "description": self.description}

    @classmethod
    def _parse(cls, name: str, o: "_Object") -> "FeatureInfo":
        return o.done(cls(name, o.get("dtype", str), o.get("hf"), o.get("description", str)))


@dataclass(frozen=True)
class TableInfo:
    """One table: the glob of its Parquet files, its columns by name and, in a build of several splits
    (``inputs.splits``), each split's files."""

    path: str
    features: dict[str, FeatureInfo]
    split_files: dict[str, tuple[str, ...]] = field(default_factory=dict)

    @classmethod
    def of(cls, path: str, features: Iterable[Feature],
           split_files: Mapping[str, Iterable[str]] | None = None) -> "TableInfo":
        return cls(path, {f.name: FeatureInfo.of(f) for f in features},
                   {split: tuple(files) for split, files in (split_files or {}).items()})

    @property
    def image_columns(self) -> tuple[str, ...]:
        """The columns holding an image or a list of images."""
        return tuple(name for name, f in self.features.items() if f.is_image or f.is_image_list)

    @property
    def data_files(self) -> dict[str, str | list[str]]:
        """Hugging Face split -> its files: each split of a several-split build is one, listing its files;
        otherwise every row is in split ``train`` (the file glob). Rows keep the episode's split in the
        ``split`` column either way."""
        if self.split_files:
            return {split: list(files) for split, files in self.split_files.items() if files}
        return {"train": self.path}

    def to_dict(self) -> dict:
        data = {"path": self.path, "features": {name: f.to_dict() for name, f in self.features.items()}}
        return data | ({"split_files": {s: list(f) for s, f in self.split_files.items()}} if self.split_files else {})

    @classmethod
    def _parse(cls, o: "_Object") -> "TableInfo":
        features = {name: FeatureInfo._parse(name, feature) for name, feature in o.obj("features").items()}
        splits = o.obj("split_files", optional=True)
        split_files = {split: splits.strings(split) for split in splits.data} if splits is not None else {}
        if splits is not None:
            splits.done(None)
        return o.done(cls(o.get("path", str), features, split_files))


@dataclass(frozen=True)
class TaskInfo:
    """A training task: the columns of ``table`` it reads and the column that is its target."""

    inputs: tuple[str, ...]
    target: str
    description: str
    table: str = "steps"

    def to_dict(self) -> dict:
        data = {"inputs": list(self.inputs), "target": self.target, "description": self.description}
        return data if self.table == "steps" else {**data, "table": self.table}

    @classmethod
    def from_dict(cls, data: Mapping, source: str = INFO, path: str = "") -> "TaskInfo":
        """The task in ``data`` (as ``samples.task_info`` and meta/info.json write it)."""
        return cls._parse(_Object(data, str(source), path))

    @classmethod
    def _parse(cls, o: "_Object") -> "TaskInfo":
        return o.done(cls(o.strings("inputs"), o.get("target", str), o.get("description", str),
                          o.get("table", str, "steps")))


@dataclass(frozen=True)
class PanoramaInfo:
    """The panorama of each step: ``format`` "cubemap" or "equirect", the name of each of its images in
    order, what a depth pixel measures, and the step columns holding one image per face (none when the build
    has no panorama)."""

    format: str
    faces: tuple[str, ...]
    depth: str
    columns: tuple[str, ...]

    @property
    def enabled(self) -> bool:
        return bool(self.columns)

    def to_dict(self) -> dict:
        return {"format": self.format, "faces": list(self.faces), "depth": self.depth, "columns": list(self.columns)}

    @classmethod
    def _parse(cls, o: "_Object") -> "PanoramaInfo":
        return o.done(cls(o.get("format", str), o.strings("faces"), o.get("depth", str), o.strings("columns")))


@dataclass(frozen=True)
class Counts:
    """Shards, episodes, step rows and instruction-reasoning rows of a build (as in meta/manifest.json)."""

    shards: int
    episodes: int
    steps: int
    reasoning: int

    def to_dict(self) -> dict:
        return {"shards": self.shards, "episodes": self.episodes, "steps": self.steps, "reasoning": self.reasoning}

    @classmethod
    def _parse(cls, o: "_Object") -> "Counts":
        return o.done(cls(o.get("shards", int), o.get("episodes", int), o.get("steps", int),
                          o.get("reasoning", int)))


@dataclass(frozen=True)
class Conventions:
    """The frame, quaternion order and units of every pose column."""

    frame: str = "Habitat: Y up, -Z forward at yaw 0, a left turn is +yaw"
    quaternion: str = "[x, y, z, w]"
    units: str = "metres, radians"

    def to_dict(self) -> dict:
        return {"frame": self.frame, "quaternion": self.quaternion, "units": self.units}

    @classmethod
    def _parse(cls, o: "_Object") -> "Conventions":
        return o.done(cls(o.get("frame", str), o.get("quaternion", str), o.get("units", str)))


@dataclass(frozen=True)
class Variant:
    """Which variant of an ablation (``dataforge ablate``) this build is: its name and recipe overrides."""

    ablation: str
    name: str
    overrides: dict[str, Any]

    def to_dict(self) -> dict:
        return {"ablation": self.ablation, "name": self.name, "overrides": self.overrides}

    @classmethod
    def _parse(cls, o: "_Object") -> "Variant":
        return o.done(cls(o.get("ablation", str), o.get("name", str), o.get("overrides", dict)))


@dataclass(frozen=True)
class Recovery:
    """The recipe's ``recovery`` section and the build's recovery counts (trajectories kept, dropped per
    reason)."""

    config: dict[str, Any]
    counts: dict[str, Any]

    def to_dict(self) -> dict:
        return {"config": self.config, "counts": self.counts}

    @classmethod
    def _parse(cls, o: "_Object") -> "Recovery":
        return o.done(cls(o.get("config", dict), o.get("counts", dict)))


@dataclass(frozen=True)
class Dagger:
    """The recipe's ``dagger`` section and the closed-loop metrics over the build's rollouts (means, counts)."""

    config: dict[str, Any]
    metrics: dict[str, Any]

    def to_dict(self) -> dict:
        return {"config": self.config, "metrics": self.metrics}

    @classmethod
    def _parse(cls, o: "_Object") -> "Dagger":
        return o.done(cls(o.get("config", dict), o.get("metrics", dict)))


@dataclass(frozen=True)
class Balance:
    """The recipe's ``rebalance`` section, the index file it wrote and the rows per class before and after
    (``dataforge.balance``)."""

    config: dict[str, Any]
    file: str
    counts_before: dict[str, int]
    counts_after: dict[str, int]

    def to_dict(self) -> dict:
        return {"config": self.config, "file": self.file, "counts_before": self.counts_before,
                "counts_after": self.counts_after}

    @classmethod
    def _parse(cls, o: "_Object") -> "Balance":
        return o.done(cls(o.get("config", dict), o.get("file", str), o.get("counts_before", dict),
                          o.get("counts_after", dict)))


@dataclass(frozen=True)
class RendererInfo:
    """The backend that rendered the build and the devices it ran on (``Renderer.device`` of each worker:
    "open3d-embree cpu", an OpenGL renderer string, ...): different backends or devices give different bytes."""

    name: str
    devices: tuple[str, ...]

    def to_dict(self) -> dict:
        return {"name": self.name, "devices": list(self.devices)}

    @classmethod
    def _parse(cls, o: "_Object") -> "RendererInfo":
        return o.done(cls(o.get("name", str), tuple(o.get("devices", list))))


@dataclass(frozen=True)
class DatasetDescription:
    """Everything a reader needs to know about a built dataset besides its rows (see the module docstring)."""

    name: str
    dataforge_version: str
    recipe: dict[str, Any]
    recipe_hash: str
    content_hash: str
    counts: Counts
    tables: dict[str, TableInfo]
    tasks: dict[str, TaskInfo]
    panorama: PanoramaInfo
    depth_encoding: DepthEncoding
    renderer: RendererInfo
    conventions: Conventions = field(default_factory=Conventions)
    variant: Variant | None = None
    recovery: Recovery | None = None
    balance: Balance | None = None
    libraries: dict[str, str] = field(default_factory=dict)
    skipped_episodes: int = 0
    dagger: Dagger | None = None
    format_defaults: dict[str, Any] = field(default_factory=dict)  # settings filled in for the episode format

    @classmethod
    def for_build(cls, recipe, counts: Mapping[str, int], content_hash: str, recipe_hash: str,
                  variant: Mapping | None = None, recovery: Mapping | None = None, balance: Mapping | None = None,
                  dagger: Mapping | None = None,
                  split_files: Mapping[str, Mapping[str, Iterable[str]]] | None = None,
                  devices: tuple[str, ...] = (), skipped_episodes: int = 0) -> "DatasetDescription":
        """The description of a build of ``recipe`` with ``counts`` (as in the manifest); ``variant``
        ``{ablation, name, overrides}`` and ``recovery`` ``{config, counts}`` as plain mappings;
        ``split_files`` {table: {split: [file]}} in a build of several splits; ``devices`` the renderer
        devices the shards were rendered on; ``skipped_episodes`` how many episodes ``on_error: skip`` left
        out."""
        split_files = split_files or {}
        # imported here: the writer's modules load trimesh and the renderers, which a reader never needs
        from . import __version__
        from .dagger import rollout_features
        from .panorama import FACE_NAMES
        from .samples import (depth_encoding, frame_features, panorama_features, reasoning_features, step_features,
                              task_info)

        pano = recipe.panorama
        return cls(
            name=recipe.name, dataforge_version=__version__, recipe=recipe.to_dict(), recipe_hash=recipe_hash,
            content_hash=content_hash, counts=Counts(**counts),
            tables={"steps": TableInfo.of(f"{STEPS_DIR}/*.parquet", step_features(recipe), split_files.get("steps")),
                    "reasoning": TableInfo.of(f"{REASONING_DIR}/*.parquet", reasoning_features(recipe),
                                              split_files.get("reasoning")),
                    **({"frames": TableInfo.of(f"{FRAMES_DIR}/*.parquet", frame_features(recipe),
                                               split_files.get("frames"))} if recipe.writes_frames_table else {}),
                    **({"rollouts": TableInfo.of(f"{ROLLOUTS_DIR}/*.parquet", rollout_features(),
                                                 split_files.get("rollouts"))} if recipe.dagger.enabled else {})},
            tasks={name: TaskInfo.from_dict(task, path=f"tasks.{name}") for name, task in task_info(recipe).items()},
            panorama=PanoramaInfo(pano.format, FACE_NAMES if pano.format == "cubemap" else EQUIRECT_FACES,
                                  PANORAMA_DEPTH[pano.format], tuple(f.name for f in panorama_features(recipe))),
            depth_encoding=depth_encoding(recipe),
            renderer=RendererInfo(recipe.renderer.name, tuple(devices)),
            variant=Variant(**variant) if variant else None,
            recovery=Recovery(**recovery) if recovery else None,
            balance=Balance(**balance) if balance else None,
            libraries=installed_versions(BYTE_MAKING_DISTRIBUTIONS), skipped_episodes=skipped_episodes,
            dagger=Dagger(**dagger) if dagger else None,
            format_defaults=recipe.format_default_values(),
        )

    @property
    def table_names(self) -> tuple[str, ...]:
        """The tables in the order to show them: DEFAULT_TABLE first, then the others by name."""
        return tuple(sorted(self.tables, key=lambda name: (name != DEFAULT_TABLE, name)))

    def to_dict(self) -> dict:
        """The JSON form written to meta/info.json."""
        data = {
            "name": self.name, "dataforge_version": self.dataforge_version, "recipe": self.recipe,
            "recipe_hash": self.recipe_hash, "content_hash": self.content_hash, "counts": self.counts.to_dict(),
            "tables": {name: table.to_dict() for name, table in self.tables.items()},
            "tasks": {name: task.to_dict() for name, task in self.tasks.items()},
            "panorama": self.panorama.to_dict(), "depth_encoding": self.depth_encoding.to_dict(),
            "renderer": self.renderer.to_dict(), "conventions": self.conventions.to_dict(),
            "libraries": dict(sorted(self.libraries.items())), "format_defaults": self.format_defaults,
        }
        optional = {"variant": self.variant, "recovery": self.recovery, "dagger": self.dagger,
                    "balance": self.balance}
        data |= {key: value.to_dict() for key, value in optional.items() if value is not None}
        return data | ({"skipped_episodes": self.skipped_episodes} if self.skipped_episodes else {})

    @classmethod
    def from_dict(cls, data: Any, source: str | Path = INFO) -> "DatasetDescription":
        """The description in ``data`` (parsed meta/info.json). A missing, mistyped or unknown key, or a task
        or panorama column that its table lacks, is an InputError naming ``source`` and the key's path."""
        o = _Object(data, str(source), "")
        tables = {name: TableInfo._parse(table) for name, table in o.obj("tables").items()}
        tasks = {name: TaskInfo._parse(task) for name, task in o.obj("tasks").items()}
        description = cls(
            name=o.get("name", str), dataforge_version=o.get("dataforge_version", str), recipe=o.get("recipe", dict),
            recipe_hash=o.get("recipe_hash", str), content_hash=o.get("content_hash", str),
            counts=Counts._parse(o.obj("counts")), tables=tables, tasks=tasks,
            panorama=PanoramaInfo._parse(o.obj("panorama")), depth_encoding=_depth_encoding(o),
            renderer=RendererInfo._parse(o.obj("renderer")), conventions=Conventions._parse(o.obj("conventions")),
            variant=_optional(o, "variant", Variant), recovery=_optional(o, "recovery", Recovery),
            balance=_optional(o, "balance", Balance), libraries=_versions(o),
            skipped_episodes=o.get("skipped_episodes", int, 0),
            dagger=_optional(o, "dagger", Dagger),
            format_defaults=o.get("format_defaults", dict, {}),
        )
        _check_columns(description, o)
        _check_recipe(description.recipe, str(source))
        return o.done(description)

    @classmethod
    def read(cls, dataset_dir, storage_options: dict | None = None) -> "DatasetDescription":
        """The description of the build in ``dataset_dir`` (a folder, an object store URI such as
        ``s3://bucket/prefix`` with ``storage_options`` as in a recipe, or a storage); InputError naming its
        meta/info.json when the folder is not a finished build or the file is malformed."""
        storage = open_storage(dataset_dir, storage_options)
        return cls.from_dict(load_meta(storage, "info"), _named(storage, INFO))

    def write(self, dataset_dir, storage_options: dict | None = None) -> None:
        """Write meta/info.json of ``dataset_dir`` (as in ``read``), complete or not at all."""
        open_storage(dataset_dir, storage_options).write_json_atomic(INFO, self.to_dict())


def load_meta(dataset_dir, name: str, storage_options: dict | None = None) -> dict:
    """The JSON of meta/<name>.json of a finished build (``dataset_dir`` as in ``DatasetDescription.read``);
    InputError when the folder is not one."""
    storage = open_storage(dataset_dir, storage_options)
    relative = f"meta/{name}.json"
    if not storage.inside(relative):
        raise InputError(_named(storage, relative), "", "leads outside the dataset folder (a symlink); not read")
    try:
        return json.loads(storage.read_text(relative))
    except FileNotFoundError:
        raise InputError(_named(storage, relative), "", "missing: the folder is not a finished dataforge build") \
            from None
    except (ValueError, RecursionError) as err:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise InputError(_named(storage, relative), "", f"not valid JSON ({err})") from None
    except OSError as err:  # a folder at its name, a symlink loop, no permission
        raise InputError(_named(storage, relative), "", f"cannot be read: {err.strerror or err}") from None


def _named(storage, relative: str) -> str:
    """How an error names a file of the dataset: its path, or its URI."""
    return f"{storage.location}/{relative}"


def _depth_encoding(o: "_Object") -> DepthEncoding:
    encoding = o.get("depth_encoding", dict)
    try:
        return DepthEncoding.from_dict(encoding)
    except KeyError as err:
        raise o.error(f"depth_encoding.{err.args[0]}", "missing") from None
    except (TypeError, ValueError) as err:
        raise o.error("depth_encoding", str(err)) from None


# The distributions whose code decides the bytes of a build (one import can come from either of two).
BYTE_MAKING_DISTRIBUTIONS = ("numpy", "opencv-python-headless", "opencv-python", "pillow", "pyarrow", "trimesh",
                             "open3d", "open3d-cpu", "pybullet", "moderngl", "scipy")


def installed_versions(distributions: Iterable[str]) -> dict[str, str]:
    """{distribution: version} of those of ``distributions`` that are installed."""
    versions = {}
    for name in distributions:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return versions


def made_with(renderer: Mapping, libraries: Mapping[str, str]) -> str:
    """One line of what decides a build's bytes besides its recipe (``RendererInfo.to_dict()``, ``libraries``):
    "rendered by raycast on open3d-embree cpu; libraries: numpy 2.4.6, ..." """
    versions = ", ".join(f"{name} {version}" for name, version in sorted(libraries.items()))
    return (f"rendered by {renderer['name']} on {', '.join(renderer['devices']) or 'no device recorded'}; "
            f"libraries: {versions or 'not recorded'}")


def _versions(o: "_Object") -> dict[str, str]:
    versions = o.get("libraries", dict, {})
    for name, version in versions.items():
        if not isinstance(version, str):
            raise o.error(f"libraries.{name}", f"expected a string, got {_json_type(version)}")
    return dict(versions)


def _optional(o: "_Object", key: str, kind):
    section = o.obj(key, optional=True)
    return None if section is None else kind._parse(section)


def _check_recipe(recipe: dict, source: str) -> None:
    """The recorded recipe is a whole, valid recipe, as a build records it (the readers index its camera,
    actions, history and license keys): RecipeError naming each wrong key, InputError naming a missing one."""
    from .recipe import recipe_from_dict

    whole = recipe_from_dict(recipe, ".", source=f"{source}: recipe").to_dict()
    missing = sorted(_key_paths(whole) - _key_paths(recipe))
    if missing:
        raise InputError(source, f"recipe.{missing[0]}", "missing (a build records every key of its recipe)")


def _key_paths(mapping: dict, prefix: str = "") -> set[str]:
    """Every key path (``camera.width``) of a nested mapping."""
    paths = set()
    for key, value in mapping.items():
        paths.add(prefix + key)
        if isinstance(value, dict):
            paths |= _key_paths(value, f"{prefix}{key}.")
    return paths


def _check_columns(description: DatasetDescription, o: "_Object") -> None:
    """Every task reads columns of a table it names; every panorama column is an image list of ``steps``."""
    for name, task in description.tasks.items():
        key = f"tasks.{name}"
        if task.table not in description.tables:
            raise o.error(f"{key}.table", f"no table {task.table!r}")
        features = description.tables[task.table].features
        for column in (*task.inputs, task.target):
            if column not in features:
                raise o.error(key, f"no column {column!r} in table {task.table!r}")
    steps = description.tables.get("steps")
    for column in description.panorama.columns:
        if steps is None or column not in steps.features or not steps.features[column].is_image_list:
            raise o.error("panorama.columns", f"{column!r} is not an image-list column of table 'steps'")


_REQUIRED = object()  # marks a key without a default
_KINDS = {str: "a string", int: "an integer", dict: "an object", list: "a list", object: "a JSON value"}


class _Object:
    """One JSON object of meta/info.json being read: typed look-ups by key; a missing or mistyped key, or one
    that this version does not know, is an InputError naming the file and the key's full path."""

    def __init__(self, data: Any, source: str, path: str):
        if not isinstance(data, dict):
            raise InputError(source, path, f"expected an object, got {_json_type(data)}")
        self.data, self.source, self.path = data, source, path
        self._read: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, message: str) -> InputError:
        return InputError(self.source, self.key(name), message)

    def get(self, name: str, kind: type = object, default: Any = _REQUIRED) -> Any:
        """The value at ``name``, which must be of ``kind`` (a key of _KINDS); ``default`` when it is absent
        and a default is given."""
        self._read.add(name)
        if name not in self.data:
            if default is _REQUIRED:
                raise self.error(name, "missing")
            return default
        value = self.data[name]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise self.error(name, f"expected {_KINDS[kind]}, got {_json_type(value)}")
        return value

    def obj(self, name: str, optional: bool = False) -> "_Object | None":
        value = self.get(name, dict, None if optional else _REQUIRED)
        return None if value is None else _Object(value, self.source, self.key(name))

    def strings(self, name: str) -> tuple[str, ...]:
        items = self.get(name, list)
        for i, item in enumerate(items):
            if not isinstance(item, str):
                raise self.error(f"{name}[{i}]", f"expected a string, got {_json_type(item)}")
        return tuple(items)

    def items(self) -> Iterator[tuple[str, "_Object"]]:
        """Every key with its value, each an object."""
        for name in self.data:
            yield name, self.obj(name)

    def done(self, result):
        """``result``, once every key of the object was read; a key left over is unknown to this version."""
        unknown = sorted(set(self.data) - self._read)
        if unknown:
            raise self.error(unknown[0], "unknown key (written by a newer dataforge?)")
        return result


def _json_type(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null",
            int: "an integer", float: "a number"}.get(type(value), type(value).__name__)
