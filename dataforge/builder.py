"""``build(recipe)`` and ``build_variants(recipes)``: plan the shards, run them on an executor, finish each
dataset. ``build`` is the one-variant case; ``ablate`` builds all of a study's variants through
``build_variants``, so both keep the same promises (cleanup on bad input, the empty-build check, the executor
and its address, atomic files, resume).

The stages live in their own modules: ``inputs`` (what the recipe's inputs stand for), ``planning`` (episodes
into shards), ``worker`` (a shard inside a worker), ``executors`` (where shards run), ``output_folder`` (lock,
resume, cleanup) and ``metadata`` (manifest, info, card).
"""
from __future__ import annotations

import errno
import os
import time
from contextlib import ExitStack, contextmanager
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import InputError, OutOfSpace, is_out_of_space
from .inputs import input_fingerprint
from .metadata import finish_dataset
from .output_folder import BUILD_FILE, OutputFolder
from .planning import BuildPlan, plan_build
from .recipe import Recipe, load_recipe, recipe_hash
from .samples import Timings, render_key


@dataclass
class BuildSummary:
    out_dir: Path
    samples: int
    episodes: int
    shards: int
    shards_skipped_done: int
    seconds: float
    timings: dict
    content_hash: str
    bytes: int = 0
    skipped_episodes: list = field(default_factory=list)
    dagger: dict | None = None  # the closed-loop metrics' summary (meta/manifest.json's dagger.metrics)

    @property
    def samples_per_second(self) -> float:
        return self.samples / self.seconds if self.seconds else 0.0


def build(recipe_or_path, *, out: str | Path | None = None, workers: int | str | None = None,
          limit: int | None = None, executor: str | None = None, address: str | None = None, overwrite: bool = False,
          progress: bool = True, overrides: Mapping[str, Any] | None = None) -> BuildSummary:
    """Build the dataset a recipe describes; arguments override the recipe's output.dir, workers, limit and
    executor, and dotted ``overrides`` ({"camera.width": 640}, the command line's ``--set``) any setting, as if
    the recipe file said so (applied before its defaults are filled in, so those that depend on a value set
    here follow it; part of the recipe's hash). Returns a summary with counts, time per stage and the content
    hash.

    Every episode is read and checked before anything is written. A rerun on the folder of an interrupted
    build of the same recipe keeps its finished shards and redoes the rest; bad input found while rendering
    (a broken mesh, say) raises InputError after removing what this build created.
    """
    if isinstance(recipe_or_path, Recipe):
        recipe = recipe_or_path.with_overrides(overrides=overrides)
    else:
        recipe = load_recipe(recipe_or_path, overrides)
    recipe = recipe.with_overrides(out=out, workers=workers, limit=limit, executor=executor)
    return build_variants([recipe], address=address, overwrite=overwrite, progress=progress)[0]


def build_variants(recipes: list[Recipe], *, labels: list[dict | None] | None = None, address: str | None = None,
                   overwrite: bool = False, progress: bool = True) -> list[BuildSummary]:
    """Build every recipe into its own ``output.dir`` from one plan: the recipes must read the same episodes
    (the first recipe plans the shards and picks the executor), so every dataset holds the same samples in
    the same order. Recipes that cast the same rays (``render_key``) share one render of each pose.
    ``labels[i]`` is recorded as recipe i's ``variant`` in its meta/info.json. Returns one summary per recipe.
    """
    started = time.perf_counter()
    _check_same_episodes(recipes)
    for recipe in recipes:
        _check_renderer(recipe)
        _check_policy(recipe)
    first = recipes[0]
    plan = plan_build(first, progress=progress and first.progress)
    inputs = input_fingerprint(first, plan.inputs)
    folders = [OutputFolder(recipe.output.dir, recipe.output.storage_options) for recipe in recipes]
    locked: list[OutputFolder] = []  # a folder that another build holds is never cleaned up by this one
    prepared: list[OutputFolder] = []
    with plan, ExitStack() as locks, _naming_a_full_disk(locked):
        try:
            for recipe, folder in zip(recipes, folders):
                locks.enter_context(folder.lock())
                locked.append(folder)
                folder.prepare(recipe_hash(recipe), inputs, overwrite, plan.shards)
                prepared.append(folder)
            records, timings, already_done = _run(recipes, folders, plan, progress and first.progress, address)
            _check_not_empty(first, records[0])
        except InputError as err:
            for folder in prepared:
                folder.discard()
            if err.file:
                raise
            raise InputError(first.source, err.field, err.message, err.episode_id) from err
        manifests = [finish_dataset(recipe, folder.storage, [done[p.name] for p in plan.shards], plan.skipped,
                                    recipe_hash(recipe), variant=label)
                     for recipe, folder, done, label in zip(recipes, folders, records,
                                                           labels or [None] * len(recipes))]
    seconds = time.perf_counter() - started
    return [_summary(folder.path, plan, manifest, t, done, seconds) for folder, manifest, t, done in
            zip(folders, manifests, timings, already_done)]


@contextmanager
def _naming_a_full_disk(locked: list[OutputFolder]):
    """Turn a full disk into ``OutOfSpace`` naming the full folder (the output folder holding the file that
    failed, when the error says which). The folders this build holds (``locked``, filled as the block runs,
    released after this) keep what a rerun resumes from, their build record and finished shards, and lose
    their temporary files; a folder whose build record could not be written is removed, as after bad input."""
    try:
        yield
    except OSError as err:
        if not is_out_of_space(err):
            raise
        for folder in locked:
            if folder.storage.exists(BUILD_FILE):
                folder.remove_stale_temps()
            else:
                folder.discard()
        failed = Path(err.filename) if isinstance(err.filename, str) else None
        full = next((f.path for f in locked if failed and failed.is_relative_to(f.path)), None)
        cause = os.strerror(err.errno if err.errno == errno.EDQUOT else errno.ENOSPC)
        raise OutOfSpace(full or (failed.parent if failed else locked[-1].path if locked else Path.cwd()),
                         cause) from None


def _check_same_episodes(recipes: list[Recipe]) -> None:
    """Variants of one build share its plan, so they must agree on everything that makes the episodes and steps."""
    def plan_key(recipe: Recipe) -> dict:
        d = recipe.to_dict()
        return {k: d[k] for k in ("inputs", "actions", "future_actions", "step_rows", "recovery", "dagger",
                                  "on_error")}

    for recipe in recipes[1:]:
        if plan_key(recipe) != plan_key(recipes[0]):
            raise InputError(recipe.source, "inputs", "every variant of one build must read the same episodes "
                                                      "with the same actions, recovery, dagger and on_error "
                                                      "settings")


def _check_renderer(recipe: Recipe) -> None:
    """The recipe's renderer and its settings, checked against the backend before any episode is read (with
    on_error: skip a typo there would otherwise make every episode fail), and the backend started once here
    (a missing EGL or GL library is one line naming the package, not a failure in every worker)."""
    from .render import check_renderer, check_renderer_settings

    try:
        check_renderer_settings(recipe.renderer.name, recipe.renderer.settings)
        check_renderer(recipe.renderer.name, recipe.renderer.settings)
    except InputError as err:
        raise InputError(err.file or recipe.source, err.field, err.message) from None


def _check_policy(recipe: Recipe) -> None:
    """The recipe's policy factory found (imported) before any episode is read: a misspelt name is one line
    naming dagger.policy, not a failure in every worker."""
    if recipe.dagger.enabled:
        from .policies import policy_factory

        try:
            policy_factory(recipe.dagger.policy)
        except InputError as err:
            raise InputError(recipe.source, err.field, err.message) from None


def _run(recipes: list[Recipe], folders: list[OutputFolder], plan: BuildPlan, progress: bool,
         address: str | None) -> tuple[list[dict[str, dict]], list[Timings], list[int]]:
    """Run the shards each recipe's folder does not hold yet, one render group after another; returns each
    recipe's records by shard name, its time per stage (a group's render counted in its first recipe) and how
    many of its shards an earlier run had finished."""
    from .executors import run_shards

    records = [folder.done(plan.shards) for folder in folders]
    already_done = [len(done) for done in records]
    timings = [Timings() for _ in recipes]
    groups: dict[str, list[int]] = {}
    for i, recipe in enumerate(recipes):
        groups.setdefault(render_key(recipe), []).append(i)
    for members in groups.values():
        todo = [p for p in plan.shards if any(p.name not in records[i] for i in members)]
        variants = [(recipes[i], folders[i].path) for i in members]
        for shard_records, shard_timings in run_shards(variants, todo, sum(p.num_steps for p in todo),
                                                       progress=progress, address=address):
            for i, record, t in zip(members, shard_records, shard_timings):
                records[i][record["name"]] = record
                timings[i].add(t)
        for i in members:  # an attempt whose worker died (and was rerun) left its temporary files
            folders[i].remove_stale_temps()
    return records, timings, already_done


def _check_not_empty(recipe: Recipe, records: dict[str, dict]) -> None:
    """With on_error: skip, a build in which every episode failed is an error, not an empty dataset (closed-loop
    rollouts that the keep filters all dropped still made their rows of table rollouts)."""
    if not any(r["files"]["steps"]["rows"] or r.get("dagger", {}).get("rollouts") for r in records.values()):
        reasons = [s["reason"] for r in records.values() for s in r["skipped"]]
        raise InputError(recipe.source, "inputs", "every episode failed" +
                         (f"; the first: {reasons[0]}" if reasons else ""))


def _summary(out_dir: Path, plan: BuildPlan, manifest: dict, timings: Timings, already_done: int,
             seconds: float) -> BuildSummary:
    records = manifest["shards"]
    return BuildSummary(out_dir=out_dir, samples=manifest["counts"]["steps"], episodes=manifest["counts"]["episodes"],
                        shards=len(plan.shards), shards_skipped_done=already_done,
                        seconds=seconds, timings=timings.seconds, content_hash=manifest["content_hash"],
                        bytes=sum(f["bytes"] for r in records for f in r["files"].values()),
                        skipped_episodes=manifest["skipped_episodes"],
                        dagger=manifest["dagger"]["metrics"] if "dagger" in manifest else None)
