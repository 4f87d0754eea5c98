"""What a recipe's ``inputs`` stand for: the reader, the episodes path and the scenes root (generating the
demo bundle into its cache when asked for), the episodes themselves, and a fingerprint of the files read.

Inputs are resolved once, when the build is planned: workers get the resolved ``Inputs``, never the recipe's
``inputs`` section to resolve again.
"""
from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from . import __version__
from .errors import InputError, unusable_path
from .recipe import Recipe
from .scene_cache import cache_root
from .shards import file_sha256

BUILT_IN_FORMATS = ("r2r_ce", "rxr_ce", "jsonl")


@dataclass(frozen=True)
class Inputs:
    """A recipe's inputs, resolved: the reader format, the episodes path (None for a custom reader that needs
    none) and the folder scene ids are relative to."""

    format: str
    episodes_path: Path | None
    scenes_root: Path


def synthetic_cache_dir() -> Path:
    """Where generated demo houses and episodes are kept: ``synthetic`` under ``scene_cache.cache_root()``."""
    return cache_root() / "synthetic"


def _synthetic_bundle(synthetic, episodes: int, splits: tuple[str, ...]) -> tuple[Path, Path]:
    """(scenes root, episodes dir) of a generated demo bundle of ``episodes`` episodes under each split name
    of ``splits`` (the same episodes in each), generating it once (atomically) if needed."""
    from .synthetic import write_demo

    named = "" if splits == ("demo",) else "-" + "+".join(splits)
    name = f"seed{synthetic.seed}-episodes{episodes}-{synthetic.up_axis}up{named}-v{__version__}"
    root = synthetic_cache_dir() / name
    if not root.exists():
        _remove_abandoned_temps(root)
        temp = root.with_name(f".{name}.{os.getpid()}.tmp")
        shutil.rmtree(temp, ignore_errors=True)
        with unusable_path(synthetic_cache_dir(), "DATAFORGE_CACHE", "write the demo houses there"):
            write_demo(temp, seed=synthetic.seed, num_episodes=episodes, up_axis=synthetic.up_axis, splits=splits)
        try:
            temp.rename(root)
        except OSError:  # another build generated it first: same bytes, keep theirs
            shutil.rmtree(temp, ignore_errors=True)
    return root / "scenes", root / "episodes"


def _remove_abandoned_temps(root: Path) -> None:
    """Delete the ``.<name>.<pid>.tmp`` folders that builds killed while generating ``root`` left behind."""
    if os.name != "posix":  # os.kill(pid, 0) probes a process only on POSIX
        return
    for temp in root.parent.glob(f".{root.name}.*.tmp"):
        pid = temp.name[len(root.name) + 2:-len(".tmp")]
        if pid.isdigit() and not _process_alive(int(pid)):
            shutil.rmtree(temp, ignore_errors=True)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        return True
    return True


def resolve_inputs(recipe: Recipe) -> Inputs:
    """The ``Inputs`` that ``recipe.inputs`` stands for (without ``inputs.scenes_root``, scene ids are relative
    to the current folder); generates the demo bundle for ``format: synthetic`` the first time."""
    inputs = recipe.inputs
    if inputs.format == "synthetic":
        scenes_root, episodes_dir = _synthetic_bundle(inputs.synthetic, _synthetic_episodes_read(inputs),
                                                      inputs.split_names)
        return Inputs("r2r_ce", episodes_dir, scenes_root)
    return Inputs(inputs.format, inputs.path, inputs.scenes_root or Path.cwd())


def _synthetic_episodes_read(inputs) -> int:
    """How many demo episodes a build reads: with ``limit`` and no ``episode_ids``, only the first ``limit``
    (generated routes only append as their number grows, so these are the first ``limit`` of the full set,
    at about 0.1 s each to generate)."""
    if inputs.limit is not None and not inputs.episode_ids:
        return min(inputs.synthetic.episodes, inputs.limit)
    return inputs.synthetic.episodes


def read_inputs(recipe: Recipe, resolved: Inputs, on_invalid=None, on_ground_truth=None, on_read=None):
    """Episodes of the recipe's inputs (streamed), split after split (``InputsConfig.split_names``),
    honouring ``inputs.episode_ids`` and ``inputs.limit`` (the first N episodes of each split); the built-in
    readers are told the recipe's action space (``actions.forward_step_m``, ``turn_step_deg``, and
    ``tilt_step_deg`` where looks exist), their size caps (``SizeCaps``), the optional instruction
    fields ``inputs.extra_columns`` asks for (and ``instruction_tokens`` for a ``dagger`` policy) and, when
    given, ``on_invalid(error)``, which receives each malformed episode's InputError instead of it stopping
    the reading. ``on_ground_truth(entries)``, when
    given, is told how many more ground-truth entries the R2R-CE and RxR-CE readers have indexed, which they do
    before a split's first episode (progress), and ``on_read(path, bytes_read, file_bytes)`` how far into each
    episode file the built-in readers are (progress)."""
    for split in recipe.inputs.split_names:
        yield from _split_episodes(recipe, resolved, split, on_invalid, on_ground_truth, on_read)


def _split_episodes(recipe: Recipe, resolved: Inputs, split: str, on_invalid, on_ground_truth, on_read):
    from .trajectories import read_episodes
    from .trajectories.r2r_ce import OPTIONAL_INSTRUCTION_FIELDS

    inputs = recipe.inputs
    options = {"split": split}
    if resolved.format in BUILT_IN_FORMATS:
        options.update(forward_step=recipe.actions.forward_step_m, turn_deg=recipe.actions.turn_step_deg)
        options["size_caps"] = inputs.size_caps
        if on_invalid is not None:
            options["on_invalid"] = on_invalid
        if on_read is not None:
            options["on_read"] = on_read
    if resolved.format in ("rxr_ce", "jsonl"):
        options["tilt_deg"] = recipe.actions.tilt_step_deg
    if resolved.format in ("r2r_ce", "rxr_ce"):
        fields = [c for c in inputs.extra_columns if c in OPTIONAL_INSTRUCTION_FIELDS]
        # a closed-loop policy observes the instruction's tokens, whether or not the rows carry them
        wanted = ["instruction_tokens"] if recipe.dagger.enabled and "instruction_tokens" not in fields else []
        options["instruction_fields"] = fields + wanted
        if on_ground_truth is not None:
            options["on_ground_truth"] = on_ground_truth
    if resolved.format == "rxr_ce":
        options.update(role=inputs.role, languages=inputs.languages)
    wanted = set(map(str, inputs.episode_ids)) if inputs.episode_ids else None
    count = 0
    for episode in read_episodes(resolved.format, resolved.episodes_path, **options):
        if wanted is not None and str(episode.episode_id) not in wanted:
            continue
        if inputs.limit is not None and count >= inputs.limit:
            return
        count += 1
        yield episode


def readable_episodes(recipe: Recipe, resolved: Inputs, skipped: list[dict], on_ground_truth=None, on_read=None):
    """``read_inputs`` (passing ``on_ground_truth`` and ``on_read`` on), its errors naming a file: the recipe's
    for the reader's own options (its format, ...).
    With on_error: skip, episodes that a built-in reader rejects are appended to ``skipped`` as
    ``{"episode_id", "reason"}``; a custom reader stops at the first one, which then cannot be skipped."""
    def skip(err: InputError) -> None:
        skipped.append({"episode_id": err.episode_id if err.episode_id is not None else err.field,
                        "reason": err.one_line()})

    try:
        yield from read_inputs(recipe, resolved, on_invalid=skip if recipe.on_error == "skip" else None,
                               on_ground_truth=on_ground_truth, on_read=on_read)
    except InputError as err:
        if not err.file:
            raise InputError(recipe.source, f"inputs.{err.field}" if err.field else "inputs", err.message) from None
        if recipe.on_error != "skip" or resolved.format in BUILT_IN_FORMATS:
            raise
        raise InputError(err.file, err.field, f"{err.message} (on_error: skip cannot skip an episode that a "
                                              "custom reader rejects)", err.episode_id) from None


def input_fingerprint(recipe: Recipe, resolved: Inputs) -> str:
    """sha256 over the episode files the build reads (a file, or a folder's files named after the split), so a
    resumed build notices input files that changed since the interrupted run. The recipe hash covers the rest."""
    path = resolved.episodes_path
    if path is None or not Path(path).exists():
        return ""
    path = Path(path)
    files = [path] if path.is_file() else sorted(
        f for f in path.rglob("*") if f.is_file() and f.name.startswith(recipe.inputs.split_names))
    digest = hashlib.sha256()
    for file in files:
        digest.update(str(file.relative_to(path) if file != path else file.name).encode())
        digest.update(file_sha256(file).encode())
    return digest.hexdigest()
