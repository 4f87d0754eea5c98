"""A shard, inside a worker: render its episodes once and write them for every variant of the build.

Executors run ``shard_work`` (or ``run_shard``) and nothing else of the build; everything a shard needs is in
its ``ShardPlan`` (the episodes, the resolved scene file) and the variants' recipes.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import gc
import json
from contextlib import ExitStack
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .errors import InputError, PolicyError
from .description import FRAMES_DIR, REASONING_DIR, ROLLOUTS_DIR, STEPS_DIR
from .output_folder import shard_record_name
from .planning import ShardPlan
from .prompts import REASONING_TASK
from .recipe import Recipe
from .samples import (PoseEncoder, PoseRenderer, Timings, episode_rows, episode_steps, frame_features, frame_rows,
                      panorama_frames, reasoning_features, step_features)
from .shards import ShardWriter, arrow_schema, file_sha256
from .storage import open_storage

RENDER_CHUNK = 8  # poses rendered at a time: an episode's raw renders are never all held at once

_worker_renderer: dict = {}


def _scene(recipe: Recipe, plan: ShardPlan):
    """The loaded scene of ``plan`` (cached per process)."""
    from .scenes import get_scene

    return get_scene(plan.scene_path, recipe.inputs.up_axis)


def _renderer(recipe: Recipe, plan: ShardPlan):
    """The worker's renderer for ``plan``'s scene: one scene is kept loaded per worker process."""
    from .render import create_renderer
    from .scenes import scene_file_key

    key = (scene_file_key(plan.scene_path), recipe.inputs.up_axis, recipe.renderer.name,
           json.dumps(recipe.renderer.settings, sort_keys=True))
    if _worker_renderer.get("key") != key:
        release_scene()  # before the next one loads: a worker never holds two scenes' textures
        renderer = create_renderer(recipe.renderer.name, _scene(recipe, plan), **recipe.renderer.settings)
        _worker_renderer.update(key=key, renderer=renderer)  # a failed start leaves none cached
    return _worker_renderer["renderer"]


def release_scene() -> None:
    """Close the worker's renderer, let go of its scene and return the freed memory to the system."""
    from .scenes import release_scenes

    _worker_renderer.pop("key", None)
    renderer = _worker_renderer.pop("renderer", None)
    if renderer is not None:
        renderer.close()
    del renderer
    release_scenes()
    gc.collect()  # the scene's arrays may sit in reference cycles (dataclasses, closures)
    return_freed_memory()


def return_freed_memory() -> None:
    """Hand memory that this process freed back to the system (glibc's malloc_trim; a no-op elsewhere): glibc
    otherwise keeps hundreds of MB of a freed scene in its arenas. Also fixes glibc's mmap threshold at
    ``MMAP_THRESHOLD_BYTES``: glibc raises it (up to 32 MiB) whenever a block that large is freed, after which
    the next scene's blocks (the GL driver's copy of a 2048 px texture is 21 MiB) come from the heap, where
    what the scene after frees stays; above a fixed threshold every block is mapped and unmapped on its own."""
    if _libc is not None:
        _libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
        _libc.malloc_trim(0)


MMAP_THRESHOLD_BYTES = 4 * 2 ** 20
_M_MMAP_THRESHOLD = -3  # glibc's malloc.h


def _load_glibc():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "malloc_trim") and hasattr(libc, "mallopt") else None  # glibc's, not musl's


_libc = _load_glibc()


@dataclass
class Trajectory:
    """One episode's worth of rows: the episode itself, or one of its recovery rollouts."""

    episode: object
    rollout: object = None
    _steps: dict = field(default_factory=dict, repr=False)

    def steps(self, recipe: Recipe):
        """The step samples under ``recipe``'s label and history settings (oracle-labelled for a rollout),
        made once per distinct settings: the render and every variant's rows ask for them, and labelling a
        rollout re-plans the oracle from each pose."""
        key = json.dumps([recipe.to_dict()["actions"], recipe.future_actions, recipe.history.frames,
                          recipe.history.policy, recipe.step_rows, recipe.history.source], sort_keys=True)
        if key not in self._steps:
            self._steps[key] = self._make_steps(recipe)
        return self._steps[key]

    def _make_steps(self, recipe: Recipe):
        if self.rollout is None:
            return episode_steps(self.episode, recipe)
        from .recovery import recovery_step_samples
        return recovery_step_samples(self.rollout, recipe.actions, recipe.future_actions,
                                     recipe.history.frames, recipe.history.policy, recipe.step_rows,
                                     recipe.history.source)

    @cached_property
    def frame_poses(self) -> list:
        """The pose of every frame, the one after each primitive action (``steps`` module docstring); replayed
        once, for the render and every variant's frame rows."""
        from .trajectories.replay import replay
        return replay(self.episode)

    def poses_to_render(self, recipe: Recipe) -> tuple[dict[int, object], set[int]]:
        """The poses ``recipe``'s rows need, by frame, and the frames among them that need a panorama: the
        rows' own and next frames; every frame when the recipe renders them (monocular frame only there)."""
        steps = self.steps(recipe)
        with_panorama = set(panorama_frames(steps))
        if recipe.renders_frames:
            return dict(enumerate(self.frame_poses)), with_panorama
        return {step.frame: step.pose for step in steps}, with_panorama


def trajectories(recipe: Recipe, episode, plan: ShardPlan, closed_loop=None) -> tuple[list[Trajectory], object]:
    """The trajectories whose rows ``episode`` gives: itself (unless recovery or dagger drop the oracle rows),
    its recovery rollouts, or its closed-loop rollout ``closed_loop`` (a ``dagger.RolloutResult``, or the
    InputError that made it fail) when kept; plus the rollouts' counts (None without recovery). An episode
    with actions alone is walked over the floor first."""
    episode = on_the_floor(recipe, episode, plan)
    if recipe.dagger.enabled:
        if isinstance(closed_loop, InputError):
            raise closed_loop
        own = [Trajectory(episode)] if recipe.dagger.keep_oracle else []
        if not closed_loop.kept:
            return own, None
        # classic DAgger labels each pose with the expert's plan; StreamVLN with the actions taken
        labelled = closed_loop.rollout if recipe.dagger.labels == "expert" else None
        return own + [Trajectory(closed_loop.episode, labelled)], None
    if not recipe.recovery.enabled:
        return [Trajectory(episode)], None
    from .recovery import recovery_rollouts

    rollouts, stats = recovery_rollouts(episode, _scene(recipe, plan), recipe.recovery)
    own = [Trajectory(episode)] if recipe.recovery.keep_oracle else []
    return own + [Trajectory(r.episode, r) for r in rollouts], stats


def on_the_floor(recipe: Recipe, episode, plan: ShardPlan):
    """``episode`` itself, or, when it has actions alone (no poses, no logged locations), with the poses of
    an agent of ``recovery.agent``'s body walking them over the scene's floor (the recovery motion's
    ``walk``), as habitat's agent follows its navmesh: dead reckoning at the start's height would float over
    stairs going down and sink into them going up. InputError when the start has no floor under it."""
    if episode.actions is None or episode.poses is not None or episode.locations is not None:
        return episode
    from .recovery.motion import Collider, walk
    try:
        poses = walk(Collider(_scene(recipe, plan), recipe.recovery.agent), episode.start, episode.actions,
                     episode.forward_step_m, episode.turn_step_deg)
    except ValueError as err:
        raise InputError("", f"episode {episode.episode_id}.start_position", str(err), episode.episode_id) from None
    return dataclasses.replace(episode, poses=tuple(poses))


def check_cameras(recipe: Recipe, plan: ShardPlan, trajectory: Trajectory, poses: dict) -> None:
    """InputError naming the episode and the step when the camera of one of ``poses`` (by frame) is inside the
    scene's geometry, under its floors, or over feet inside it (``Collider.inside_geometry``, the body of
    ``recovery.agent``): its frame would show the inside of a mesh, which a trainer would take for a view.
    Nothing is checked with ``camera.refuse_inside_geometry: false``."""
    from .recovery.motion import Collider

    if not recipe.camera.refuse_inside_geometry:
        return
    frames = sorted(poses)
    sensor_height = recipe.camera.sensor_height_m
    cameras = np.array([poses[f].position for f in frames]).reshape(-1, 3) + [0.0, sensor_height, 0.0]
    inside = Collider(_scene(recipe, plan), recipe.recovery.agent).inside_geometry(cameras, sensor_height)
    if inside.any():
        k = int(np.argmax(inside))
        episode_id = trajectory.episode.episode_id
        raise InputError("", f"episode {episode_id}", f"step {frames[k]}: the camera at "
                         f"({', '.join(f'{v:.2f}' for v in cameras[k])}) is inside the scene's geometry, under "
                         f"its floors or over feet inside it ({int(inside.sum())} of {len(frames)} poses are); "
                         "refused rather than rendered", episode_id)


def episode_batch_size(recipe: Recipe) -> int:
    """Episodes of a shard run at once: ``dagger.batch_size`` with the closed loop (one policy call for all),
    else 1."""
    return recipe.dagger.batch_size if recipe.dagger.enabled else 1


def _batches(episodes, size: int):
    """``episodes`` in lists of ``size``."""
    batch = []
    for episode in episodes:
        batch.append(episode)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def closed_loop(recipe: Recipe, batch: list, plan: ShardPlan, renderer, timings: Timings) \
        -> tuple[dict, tuple[int, int]]:
    """The closed-loop rollouts of ``batch`` (``recipe.dagger``), by episode id: a ``dagger.RolloutResult``,
    or the InputError of an episode that cannot have one (no goal); and the policy's (calls, observations).
    A policy's failure raises PolicyError."""
    from .dagger import Eyes, run_rollouts, worker_policy
    from .recovery.navigation import NavGrid

    config = recipe.dagger
    results: dict = {}
    runnable, calls = [], (0, 0)
    for episode in batch:
        if episode.goal is None:
            results[str(episode.episode_id)] = InputError("", f"episode {episode.episode_id}.goals",
                                                          "no goal to roll out toward", str(episode.episode_id))
        else:
            runnable.append(episode)
    if runnable:
        scene = _scene(recipe, plan)
        grid = NavGrid.for_scene(scene, config.agent)

        def distances(episode, points):
            return [grid.geodesic_distance(point, episode.goal) for point in points]

        for episode in list(runnable):  # no walkable way to the goal: no expert, and metrics of inf metres
            if not np.isfinite(distances(episode, [episode.start.position])[0]):
                runnable.remove(episode)
                results[str(episode.episode_id)] = InputError(
                    "", f"episode {episode.episode_id}.goals", "the goal cannot be reached from the start over the "
                    f"scene's walkable floor (a step higher than dagger.agent.max_climb_m {config.agent.max_climb_m:g}"
                    " m, or a gap); nothing to roll out toward", str(episode.episode_id))
    if runnable:
        with timings.stage("rollout"):
            policy = worker_policy(config, recipe.source)
            for result in run_rollouts(runnable, scene, Eyes(renderer.renderer, recipe.camera), config, policy,
                                       distances):
                results[str(result.episode.extra["dagger_of"])] = result
        calls = (policy.calls, policy.observations)
    return results, calls


def run_shard(variants: list[tuple[Recipe, Path]], plan: ShardPlan, on_episode=None) \
        -> tuple[list[dict], list[Timings]]:
    """Render one shard once and write it for every ``(recipe, out_dir)`` variant (they must share
    ``render_key``); returns per variant its manifest record and its time per stage (the shared render is
    counted in the first variant's).

    ``on_episode(num_samples)`` is called after each episode (progress reporting).
    """
    work = shard_work(variants, plan)
    while True:
        try:
            samples = next(work)
        except StopIteration as done:
            return done.value
        if on_episode:
            on_episode(samples)


def shard_work(variants: list[tuple[Recipe, Path]], plan: ShardPlan):
    """``run_shard`` as a generator: yields the number of samples written after each of the plan's episodes
    (0 for a skipped one) and returns ``(records, timings)``. Closing it early leaves no shard file."""
    timings = [Timings() for _ in variants]
    writers = [_VariantWriter(recipe, out_dir, plan, t) for (recipe, out_dir), t in zip(variants, timings)]
    encoders = [PoseEncoder(recipe, t) for (recipe, _), t in zip(variants, timings)]
    made = _EpisodeMaker(variants, plan, encoders, timings[0])
    with ExitStack() as stack:
        for writer in writers:
            writer.open(stack)
        for outcome in made.episodes(plan.episodes):
            for writer, (rows, rollout) in zip(writers, outcome.per_variant()):
                writer.add(outcome, rows, rollout)
            yield outcome.samples
        for writer in writers:
            writer.flush()
    return [writer.finish(made.device) for writer in writers], timings


@dataclass
class EpisodeOutcome:
    """What one of a plan's episodes gave: per variant its rows ``[(trajectory's episode id, step rows,
    reasoning row, frame rows)]`` (empty lists when it was skipped, for ``skipped`` the reason), the recovery
    rollouts' counts (None without recovery), the number of step samples, and with ``recipe.dagger`` its
    closed-loop rollout and the policy calls of its batch (on the batch's first episode). Plain data: a part of a shard
    made in another process comes back as a list of them (``run_part``)."""

    episode_id: str
    rows: list
    stats: object = None
    samples: int = 0
    skipped: str | None = None
    rollout_rows: list | None = None  # per variant its closed-loop rollout's row of table rollouts, if any
    policy_calls: tuple[int, int] = (0, 0)  # the policy's (calls, observations) made for it and its batch

    def per_variant(self):
        """(rows, rollout row or None) of each variant, in order."""
        return zip(self.rows, self.rollout_rows or [None] * len(self.rows))


class _EpisodeMaker:
    """Renders and encodes a plan's episodes one at a time, for every variant's encoder (the first variant's
    recipe says what to render); an episode that fails with ``on_error: skip`` is an outcome with its reason."""

    def __init__(self, variants: list[tuple[Recipe, Path]], plan: ShardPlan, encoders: list[PoseEncoder],
                 render_timings: Timings):
        self.recipes = [recipe for recipe, _ in variants]
        self.plan, self.encoders, self.render_timings = plan, encoders, render_timings
        self.renderer = self.scene_error = None

    @property
    def device(self) -> str:
        return getattr(self.renderer.renderer, "device", "") if self.renderer is not None else ""

    def episodes(self, episodes):
        """The outcome of each of ``episodes``, in order; with ``recipe.dagger`` the closed loop runs them
        ``dagger.batch_size`` at a time (one policy call per step for the whole batch)."""
        first = self.recipes[0]
        for batch in _batches(episodes, episode_batch_size(first)):
            rollouts: dict = {}  # filled by the batch's first episode, for all of them
            for episode in batch:
                yield self.episode(episode, rollouts, batch)

    def episode(self, episode, rollouts: dict, batch: list) -> EpisodeOutcome:
        first = self.recipes[0]
        result, calls = None, (0, 0)
        try:
            if self.scene_error is not None:  # the shard's one scene did not load: no need to read it again
                raise self.scene_error
            if self.renderer is None:
                try:
                    self.renderer = PoseRenderer(first, _renderer(first, self.plan), self.render_timings)
                except InputError as err:
                    self.scene_error = err
                    raise
            if first.dagger.enabled and not rollouts:
                made_rollouts, calls = closed_loop(first, batch, self.plan, self.renderer, self.render_timings)
                rollouts.update(made_rollouts)
            result = rollouts.get(str(episode.episode_id))
            made, stats = trajectories(first, episode, self.plan, result)
            rows_per_variant, samples = [[] for _ in self.recipes], 0
            for trajectory in made:
                poses, with_panorama = trajectory.poses_to_render(first)
                check_cameras(first, self.plan, trajectory, poses)
                encoded = _render_and_encode(self.renderer, self.encoders, poses, with_panorama)
                for recipe, rows, mine in zip(self.recipes, rows_per_variant, encoded):
                    rows.append((str(trajectory.episode.episode_id), *_rows(recipe, trajectory, mine)))
                samples += len(trajectory.steps(first))
        except InputError as err:
            if first.on_error != "skip" or isinstance(err, PolicyError):
                raise
            return EpisodeOutcome(str(episode.episode_id), [[] for _ in self.recipes], skipped=err.one_line(),
                                  policy_calls=calls)
        rollout_rows = None
        if result is not None and not isinstance(result, InputError):
            from .dagger import rollout_row
            rollout_rows = [rollout_row(result, recipe.dagger) for recipe in self.recipes]
        return EpisodeOutcome(str(episode.episode_id), rows_per_variant, stats, samples, rollout_rows=rollout_rows,
                              policy_calls=calls)


def _rows(recipe: Recipe, trajectory: Trajectory, encoded: dict):
    """(step rows, reasoning row, frame rows) of ``trajectory`` under ``recipe`` from its encoded poses by
    frame."""
    frames = frame_rows(trajectory.episode, recipe, trajectory.frame_poses, encoded) \
        if recipe.writes_frames_table else []
    return (*episode_rows(trajectory.episode, recipe, trajectory.steps(recipe), encoded), frames)


def split_plan(plan: ShardPlan, parts: int, batch_size: int = 1) -> list[ShardPlan]:
    """``plan`` cut into at most ``parts`` plans of consecutive episodes (as even in count as can be), for
    several workers to share one shard's episodes: ``run_part`` makes each, ``assemble_shard`` writes the
    shard from their outcomes in order, the same bytes as ``run_shard`` of the whole plan. The cuts fall
    between batches of ``batch_size`` episodes counted from the shard's first (``episode_batch_size``), so
    that a policy is asked about the same batches as in one worker."""
    episodes = list(plan.episodes)
    batches = -(-len(episodes) // batch_size)
    parts = max(1, min(parts, batches))
    bounds = [min(len(episodes), round(i * batches / parts) * batch_size) for i in range(parts + 1)]
    return [dataclasses.replace(plan, episodes=episodes[start:end], num_steps=0)
            for start, end in zip(bounds, bounds[1:])]


def run_part(variants: list[tuple[Recipe, Path]], part: ShardPlan, on_episode=None) \
        -> tuple[list[EpisodeOutcome], list[Timings], str]:
    """Render and encode the episodes of ``part`` (of ``split_plan``) for every variant, writing nothing:
    their outcomes in order, the time per stage per variant and the renderer's device."""
    timings = [Timings() for _ in variants]
    encoders = [PoseEncoder(recipe, t) for (recipe, _), t in zip(variants, timings)]
    made = _EpisodeMaker(variants, part, encoders, timings[0])
    outcomes = []
    for outcome in made.episodes(part.episodes):
        outcomes.append(outcome)
        if on_episode:
            on_episode(outcomes[-1].samples)
    return outcomes, timings, made.device


def assemble_shard(variants: list[tuple[Recipe, Path]], plan: ShardPlan,
                   parts: list[tuple[list[EpisodeOutcome], list[Timings], str]]) -> tuple[list[dict], list[Timings]]:
    """Write the shard ``plan`` for every variant from the ``run_part`` results of its ``split_plan`` parts,
    in order; returns what ``run_shard`` does (the parts' times summed, the writing added)."""
    timings = [Timings() for _ in variants]
    for _, part_timings, _ in parts:
        for total, part in zip(timings, part_timings):
            total.add(part)
    writers = [_VariantWriter(recipe, out_dir, plan, t) for (recipe, out_dir), t in zip(variants, timings)]
    with ExitStack() as stack:
        for writer in writers:
            writer.open(stack)
        for outcomes, _, _ in parts:
            for outcome in outcomes:
                for writer, (rows, rollout) in zip(writers, outcome.per_variant()):
                    writer.add(outcome, rows, rollout)
        for writer in writers:
            writer.flush()
    device = next((device for _, _, device in parts if device), "")
    return [writer.finish(device) for writer in writers], timings


def _render_and_encode(renderer: PoseRenderer, encoders: list[PoseEncoder], poses: dict[int, object],
                       with_panorama: set[int]) -> list[dict]:
    """Each encoder's encoded poses by frame, rendering ``RENDER_CHUNK`` poses at a time (each render shared by
    all): the frames in ``with_panorama`` with their panorama, the others as the monocular frame alone."""
    encoded: list[dict] = [{} for _ in encoders]
    for panorama in (True, False):
        frames = [f for f in sorted(poses) if (f in with_panorama) == panorama]
        for start in range(0, len(frames), RENDER_CHUNK):
            chunk = frames[start:start + RENDER_CHUNK]
            rendered = renderer.render([poses[f] for f in chunk], with_panorama=panorama)
            shared: dict = {}
            for encoder, mine in zip(encoders, encoded):
                mine.update(zip(chunk, encoder.encode(rendered, shared)))
    return encoded


def unseen_files(variants: list[tuple[Recipe, Path]], records: list[dict]) -> list[tuple[object, str]]:
    """``(out_dir, path)`` of each file of the shard ``records`` (one per variant) that this process does not
    see in its variant's folder."""
    unseen = []
    for record, (recipe, out_dir) in zip(records, variants):
        storage = open_storage(out_dir, recipe.output.storage_options)
        unseen += [(out_dir, f["path"]) for f in record["files"].values() if not storage.is_file(f["path"])]
    return unseen


def _file_record(staged: Path, relative: str, rows: int) -> dict:
    return {"path": relative, "rows": rows, "bytes": staged.stat().st_size, "sha256": file_sha256(staged)}


class _VariantWriter:
    """The shard files (one per table) of one variant of a shard."""

    def __init__(self, recipe: Recipe, out_dir, plan: ShardPlan, timings: Timings):
        self.recipe, self.plan, self.timings = recipe, plan, timings
        self.storage = open_storage(out_dir, recipe.output.storage_options)
        self.with_reasoning = REASONING_TASK.name in recipe.tasks
        self.with_frames = recipe.writes_frames_table
        self.frames: list[tuple[dict, int]] = []  # table frames' rows, written sorted when the shard is done
        self.sources: list[str] = []  # the plan's episodes that were done
        self.episodes: list[str] = []  # the episodes whose rows are in the shard (with their rollouts)
        self.skipped: list[dict] = []
        self.recovery = None
        self.with_rollouts = recipe.dagger.enabled
        self.dagger: dict = {"rollouts": 0, "kept": 0, "policy_calls": 0, "policy_observations": 0}

    def open(self, stack: ExitStack) -> None:
        row_group = self.recipe.output.row_group_bytes
        folders = {"steps": STEPS_DIR, "reasoning": REASONING_DIR,
                   **({"frames": FRAMES_DIR} if self.with_frames else {}),
                   **({"rollouts": ROLLOUTS_DIR} if self.with_rollouts else {})}
        self.files = {kind: f"{folder}/{self.plan.name}.parquet" for kind, folder in folders.items()}
        for relative in (*self.files.values(), shard_record_name(self.plan.name)):
            self.storage.check_inside(relative)
        self.staged = {kind: self.storage.staging_path(relative) for kind, relative in self.files.items()}
        self.steps_out = stack.enter_context(
            ShardWriter(self.staged["steps"], arrow_schema(step_features(self.recipe)), row_group))
        self.reasoning_out = stack.enter_context(
            ShardWriter(self.staged["reasoning"], arrow_schema(reasoning_features(self.recipe)), row_group))
        if self.with_frames:
            self.frames_out = stack.enter_context(
                ShardWriter(self.staged["frames"], arrow_schema(frame_features(self.recipe)), row_group))
        if self.with_rollouts:
            from .dagger import rollout_features
            self.rollouts_out = stack.enter_context(
                ShardWriter(self.staged["rollouts"], arrow_schema(rollout_features()), row_group))

    def add(self, outcome: EpisodeOutcome, made: list, rollout: dict | None = None) -> None:
        """Write this variant's rows of one of the plan's episodes (``made``: its part of ``outcome.rows``),
        or record it as skipped; and its closed-loop rollout's row."""
        self.dagger["policy_calls"] += outcome.policy_calls[0]
        self.dagger["policy_observations"] += outcome.policy_calls[1]
        if outcome.skipped is not None:
            self.skipped.append({"episode_id": outcome.episode_id, "reason": outcome.skipped})
            return
        with self.timings.stage("write"):
            for episode_id, rows, reasoning, frames in made:
                self.frames.extend(frames)
                for row, nbytes in rows:
                    self.steps_out.add(row, nbytes)
                if self.with_reasoning:
                    self.reasoning_out.add(*reasoning)
                self.episodes.append(episode_id)
            if rollout is not None:
                from .dagger import METRIC_COLUMNS
                self.rollouts_out.add(rollout, 0)
                self.dagger["rollouts"] += 1
                self.dagger["kept"] += int(rollout["kept"])
                for name in METRIC_COLUMNS:
                    self.dagger[name] = self.dagger.get(name, 0) + rollout[name]
        self.sources.append(outcome.episode_id)
        if outcome.stats is not None:
            self.recovery = outcome.stats if self.recovery is None else self.recovery + outcome.stats

    def flush(self) -> None:
        with self.timings.stage("write"):
            self.steps_out.flush()
            self.reasoning_out.flush()
            if self.with_frames:
                # sorted by (episode_id, frame_index): each episode's frames are in order already
                for row, nbytes in sorted(self.frames, key=lambda item: item[0]["episode_id"]):
                    self.frames_out.add(row, nbytes)
                self.frames_out.flush()
            if self.with_rollouts:
                self.rollouts_out.flush()

    def finish(self, device: str) -> dict:
        """Publish the shard's files, then its record (which makes the shard done); returns the record.
        ``device`` is the renderer's (records are not hashed: a shard rendered on another device shows in
        meta/info.json, not in the content hash)."""
        rows = {"steps": self.steps_out.rows, "reasoning": self.reasoning_out.rows,
                **({"frames": self.frames_out.rows} if self.with_frames else {}),
                **({"rollouts": self.rollouts_out.rows} if self.with_rollouts else {})}
        record = {
            "name": self.plan.name, "index": self.plan.index, "split": self.plan.split,
            "scene_id": self.plan.scene_id, "device": device,
            "sources": self.sources, "episodes": self.episodes, "skipped": self.skipped,
            "files": {kind: _file_record(self.staged[kind], relative, rows[kind])
                      for kind, relative in self.files.items()},
        }
        if self.recipe.recovery.enabled:
            record["recovery"] = self.recovery.to_dict() if self.recovery is not None else {}
        if self.with_rollouts:
            record["dagger"] = self.dagger
        for kind, relative in self.files.items():
            self.storage.publish(self.staged[kind], relative)
        self.storage.write_json_atomic(shard_record_name(self.plan.name), record)
        return record
