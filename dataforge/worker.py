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

from .errors import InputError
from .description import FRAMES_DIR, REASONING_DIR, STEPS_DIR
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


def trajectories(recipe: Recipe, episode, plan: ShardPlan) -> tuple[list[Trajectory], object]:
    """The trajectories whose rows ``episode`` gives: itself (unless recovery drops the oracle rows; walked
    over the floor when it has actions alone) and its recovery rollouts; plus the rollouts' counts (None
    without recovery)."""
    episode = on_the_floor(recipe, episode, plan)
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
    ``recovery.agent``): its frame would show the inside of a mesh, which a trainer would take for a view."""
    from .recovery.motion import Collider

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
    first = variants[0][0]
    writers = [_VariantWriter(recipe, out_dir, plan, t) for (recipe, out_dir), t in zip(variants, timings)]
    with ExitStack() as stack:
        for writer in writers:
            writer.open(stack)
        renderer = scene_error = None
        for episode in plan.episodes:
            try:
                if scene_error is not None:  # the shard's one scene did not load: no need to read it again
                    raise scene_error
                if renderer is None:
                    try:
                        renderer = PoseRenderer(first, _renderer(first, plan), timings[0])
                    except InputError as err:
                        scene_error = err
                        raise
                made, stats = trajectories(first, episode, plan)
                rows_per_writer, samples = [[] for _ in writers], 0
                for trajectory in made:
                    poses, with_panorama = trajectory.poses_to_render(first)
                    check_cameras(first, plan, trajectory, poses)
                    encoded = _render_and_encode(renderer, [w.encoder for w in writers], poses, with_panorama)
                    for writer, rows, mine in zip(writers, rows_per_writer, encoded):
                        rows.append((trajectory, *writer.rows(trajectory, mine)))
                    samples += len(trajectory.steps(first))
            except InputError as err:
                if first.on_error != "skip":
                    raise
                for writer in writers:
                    writer.skipped.append({"episode_id": str(episode.episode_id), "reason": err.one_line()})
                yield 0
                continue
            for writer, rows in zip(writers, rows_per_writer):
                writer.write(episode, rows, stats)
            yield samples
        for writer in writers:
            writer.flush()
    device = getattr(renderer.renderer, "device", "") if renderer is not None else ""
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
    """The encoder and the shard files (one per table) of one variant of a shard."""

    def __init__(self, recipe: Recipe, out_dir, plan: ShardPlan, timings: Timings):
        self.recipe, self.plan, self.timings = recipe, plan, timings
        self.storage = open_storage(out_dir, recipe.output.storage_options)
        self.encoder = PoseEncoder(recipe, timings)
        self.with_reasoning = REASONING_TASK.name in recipe.tasks
        self.with_frames = recipe.writes_frames_table
        self.frames: list[tuple[dict, int]] = []  # table frames' rows, written sorted when the shard is done
        self.sources: list[str] = []  # the plan's episodes that were done
        self.episodes: list[str] = []  # the episodes whose rows are in the shard (with their rollouts)
        self.skipped: list[dict] = []
        self.recovery = None

    def open(self, stack: ExitStack) -> None:
        row_group = self.recipe.output.row_group_bytes
        folders = {"steps": STEPS_DIR, "reasoning": REASONING_DIR,
                   **({"frames": FRAMES_DIR} if self.with_frames else {})}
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

    def rows(self, trajectory: Trajectory, encoded: dict):
        """(step rows, reasoning row, frame rows) of ``trajectory`` from its encoded poses by frame."""
        frames = frame_rows(trajectory.episode, self.recipe, trajectory.frame_poses, encoded) \
            if self.with_frames else []
        return (*episode_rows(trajectory.episode, self.recipe, trajectory.steps(self.recipe), encoded), frames)

    def write(self, source, made: list, recovery_stats) -> None:
        """Write the rows of the plan's episode ``source``: ``made`` [(trajectory, step rows, reasoning row,
        frame rows)]."""
        with self.timings.stage("write"):
            for trajectory, rows, reasoning, frames in made:
                self.frames.extend(frames)
                for row, nbytes in rows:
                    self.steps_out.add(row, nbytes)
                if self.with_reasoning:
                    self.reasoning_out.add(*reasoning)
                self.episodes.append(str(trajectory.episode.episode_id))
        self.sources.append(str(source.episode_id))
        if recovery_stats is not None:
            self.recovery = recovery_stats if self.recovery is None else self.recovery + recovery_stats

    def flush(self) -> None:
        with self.timings.stage("write"):
            self.steps_out.flush()
            self.reasoning_out.flush()
            if self.with_frames:
                # sorted by (episode_id, frame_index): each episode's frames are in order already
                for row, nbytes in sorted(self.frames, key=lambda item: item[0]["episode_id"]):
                    self.frames_out.add(row, nbytes)
                self.frames_out.flush()

    def finish(self, device: str) -> dict:
        """Publish the shard's files, then its record (which makes the shard done); returns the record.
        ``device`` is the renderer's (records are not hashed: a shard rendered on another device shows in
        meta/info.json, not in the content hash)."""
        rows = {"steps": self.steps_out.rows, "reasoning": self.reasoning_out.rows,
                **({"frames": self.frames_out.rows} if self.with_frames else {})}
        record = {
            "name": self.plan.name, "index": self.plan.index, "split": self.plan.split,
            "scene_id": self.plan.scene_id, "device": device,
            "sources": self.sources, "episodes": self.episodes, "skipped": self.skipped,
            "files": {kind: _file_record(self.staged[kind], relative, rows[kind])
                      for kind, relative in self.files.items()},
        }
        if self.recipe.recovery.enabled:
            record["recovery"] = self.recovery.to_dict() if self.recovery is not None else {}
        for kind, relative in self.files.items():
            self.storage.publish(self.staged[kind], relative)
        self.storage.write_json_atomic(shard_record_name(self.plan.name), record)
        return record
