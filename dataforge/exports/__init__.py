"""Exports of a built dataset to the layouts that VLN trainers read, and their registry.

    export("build/r2r", "lerobot", "exports/r2r_lerobot")    # or: dataforge export build/r2r --to lerobot OUT

Built in: ``streamvln`` (StreamVLN's VLNActionDataset: annotations.json + one video folder of frames per
episode, a frame per primitive action; needs the build's ``frames`` table), ``navila`` (NaVILA's
LazyVLNCEDataset: one record per steps row with the frame paths up to it, every primitive action's where the
build has table frames, the instruction and the next action in words), ``lerobot`` (a LeRobot v3.0 dataset,
one LeRobot frame per primitive action where the build has table frames, else per merged step) and
``internnav`` (InternNav's LerobotAsLmdb: LeRobot v2.1 folders per scene, a row and rgb and depth arrays per
primitive action). Each module names the file and commit of the reader it follows, and those whose trainer
has one sensor and granularity declare it (``TRAINED_ON``: ``trainer_mismatch`` says how a build differs).

An exporter is a callable ``exporter(dataset_dir, description, out_dir, progress, **options) -> str`` (options
such as ``fps``, only those it declares as keyword parameters): it reads the build
in ``dataset_dir`` (``description`` is its ``DatasetDescription``), writes everything into ``out_dir`` (an empty
folder that exists), shows a tqdm bar unless ``progress`` is false, and returns a one-line summary of what it
wrote; bad input is an ``InputError`` naming the file and the field. Another package adds one by declaring an
entry point in the group ``dataforge.exporters`` (``name = "package.module:function"``), or a program calls
``register_exporter``; names resolve in that order: ``register_exporter`` calls, the built-ins, entry points.

``export`` makes every exporter atomic: it writes into a hidden folder beside OUT and renames it to OUT at the
end, so OUT is complete or absent (a failed or interrupted export leaves nothing); an existing OUT is replaced
only with ``overwrite``, and only when it is empty or an earlier export (it holds ``EXPORT_MARKER``, which
``export`` writes): the rule of every command that writes (``output_folder.check_writable``).
"""
from __future__ import annotations

import inspect
import shutil
from pathlib import Path
from typing import Callable, Union

from ..dataset_check import checked_dataset
from ..description import INFO, DatasetDescription
from ..errors import InputError, unusable_path
from ..output_folder import check_writable
from ..registry import Registry
from ..shards import json_text
from ..storage import LocalStorage, outermost_missing

ENTRY_POINT_GROUP = "dataforge.exporters"
EXPORT_MARKER = ".dataforge-export.json"  # {format, dataset}: what made the folder (an export may replace it)

Exporter = Callable[[Path, DatasetDescription, Path, bool], str]

_EXPORTERS = Registry(ENTRY_POINT_GROUP, {
    "internnav": "dataforge.exports.internnav:export",
    "lerobot": "dataforge.exports.lerobot:export",
    "navila": "dataforge.exports.navila:export",
    "streamvln": "dataforge.exports.streamvln:export",
}, field="--to", kind="export format")


def register_exporter(name: str, exporter: Union[Exporter, str]) -> None:
    """Make ``exporter`` (a callable, or its "module:attribute" path) available as ``name``, overriding any
    built-in or entry point of that name."""
    _EXPORTERS.register(name, exporter)


def available_exporters() -> list[str]:
    """Sorted names of every format that ``export`` accepts."""
    return _EXPORTERS.names()


def exporter_for(name: str) -> Exporter:
    """The exporter registered as ``name``, its module imported; InputError for an unknown name."""
    return _EXPORTERS.load(name)


def export(dataset_dir, to: str, out, overwrite: bool = False, progress: bool = True, **options) -> str:
    """Export the build in ``dataset_dir`` to format ``to`` in folder ``out``; the exporter's summary line.
    ``options`` (such as ``fps``) go to the exporter as keyword arguments, refused where it takes none such.

    InputError (nothing written) for an unknown format, a folder that is not a finished build or does not
    pass ``dataset_check.checked_dataset`` (a shard missing, cut short, ...), an ``out`` that exists (without
    ``overwrite``) or that holds or lies inside the dataset, an option the exporter does not take; the
    exporter's own InputError leaves nothing behind either.
    """
    dataset_dir, out = Path(dataset_dir), Path(out)
    exporter = exporter_for(to)
    _check_options(exporter, to, options)
    description = checked_dataset(dataset_dir)[0]
    _check_out(dataset_dir, out, overwrite)
    temp, old = out.parent / f".{out.name}.export-tmp", out.parent / f".{out.name}.export-old"
    created = outermost_missing(out.parent)
    for stale in (temp, old):  # a killed export's leftovers
        shutil.rmtree(stale, ignore_errors=True)
    try:
        with unusable_path(out, "OUT", "create the folder"):
            temp.mkdir(parents=True)
        summary = exporter(dataset_dir, description, temp, progress, **options)
        (temp / EXPORT_MARKER).write_text(json_text({"format": to, "dataset": description.name}))
        if out.exists():
            out.rename(old)
        temp.rename(out)
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        if created is not None and not out.exists():
            shutil.rmtree(created, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)
    return summary


def trainer_mismatch(dataset_dir, to: str) -> str | None:
    """One line saying how the build in ``dataset_dir`` differs in camera or granularity from what the trainer
    of format ``to`` was trained on (its exporter module's ``TRAINED_ON``), or None."""
    trained_on = getattr(inspect.getmodule(exporter_for(to)), "TRAINED_ON", None)
    return trained_on.mismatch(DatasetDescription.read(Path(dataset_dir))) if trained_on is not None else None


def _check_options(exporter: Exporter, to: str, options: dict) -> None:
    accepted = inspect.signature(exporter).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in accepted.values()):
        return
    for name in options:
        if name not in accepted:
            raise InputError("", f"--{name}", f"the {to} export takes no {name}")


def _check_out(dataset_dir: Path, out: Path, overwrite: bool) -> None:
    source, target = dataset_dir.resolve(), out.resolve()
    if target == source or source.is_relative_to(target) or target.is_relative_to(source):
        raise InputError(out, "OUT", f"overlaps the dataset folder {dataset_dir}; export to a folder outside it")
    if out.exists() and not out.is_dir():
        raise InputError(out, "OUT", "exists and is not a folder")
    if out.exists() and not overwrite:
        raise InputError(out, "OUT", "exists; pass --overwrite to replace it")
    if out.exists() and (out / INFO).is_file() and (out / "data" / "steps").is_dir():
        raise InputError(out, "OUT", "holds a dataforge build, which an export never replaces")
    if out.exists():
        check_writable(LocalStorage(out), "OUT", marker=EXPORT_MARKER, own=(), what="export")
