"""Planning a build: read and replay every episode (which checks them), resolve their scenes, and cut them into
shards.

A shard is a deterministic group of episodes of one scene, sized by an estimate of its bytes; it is the unit
of work and of resume.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .errors import InputError
from .inputs import Inputs, readable_episodes, resolve_inputs
from .recipe import Recipe
from .samples import episode_steps

# Rough encoded bytes per pixel, used only to size shards before anything is rendered (measured on the demo
# house; colormapped depth is smooth and compresses far better than RGB).
_RGB_BYTES_PER_PIXEL = {"jpeg": 0.3, "webp": 0.15, "png": 1.5}
_DEPTH_BYTES_PER_PIXEL = {"jpeg": 0.1, "webp": 0.05, "png": 0.15}


@dataclass
class ShardPlan:
    """The episodes of one shard, all of one split and one scene, and that scene's mesh file."""

    index: int
    split: str
    scene_id: str
    scene_path: Path
    episodes: list
    num_steps: int

    @property
    def name(self) -> str:
        return f"shard-{self.index:05d}"


@dataclass
class BuildPlan:
    """Every shard of a build, the resolved inputs they come from, and the episodes left out
    (``{"episode_id", "reason"}``, with ``on_error: skip``)."""

    inputs: Inputs
    shards: list[ShardPlan]
    skipped: list[dict]


def estimated_step_bytes(recipe: Recipe) -> int:
    """Estimated encoded bytes of one step row (monocular frame, panoramas now and next, history)."""
    rgb_bpp = _RGB_BYTES_PER_PIXEL[recipe.images.codec]
    depth_bpp = _DEPTH_BYTES_PER_PIXEL[recipe.images.depth_codec]
    mono = recipe.camera.width * recipe.camera.height * rgb_bpp
    pano = recipe.panorama
    pano_px = 4 * pano.face_size ** 2 if pano.format == "cubemap" else 2 * pano.equirect_height ** 2
    history = recipe.history.frames * mono if recipe.history.storage == "embed" else 0
    return int(mono + history + 2 * pano_px * (rgb_bpp + depth_bpp))


def plan_shards(episodes_with_steps: list[tuple[object, int]], scene_paths: dict[str, Path],
                recipe: Recipe) -> list[ShardPlan]:
    """Group episodes by scene (sorted) and split (in the order read; episodes in file order), then cut each
    group into shards of at most ``output.shard_bytes`` (estimated): a shard holds one split, so that each
    split is a list of files (a Hugging Face split)."""
    by_group: dict[tuple[str, str], list[tuple[object, int]]] = {}
    for episode, steps in episodes_with_steps:
        by_group.setdefault((episode.split, episode.scene_id), []).append((episode, steps))
    splits = list(dict.fromkeys(split for split, _ in by_group))
    budget = recipe.output.shard_bytes
    step_bytes = estimated_step_bytes(recipe)
    plans: list[ShardPlan] = []
    for split, scene_id in sorted(by_group, key=lambda key: (key[1], splits.index(key[0]))):
        current: list = []
        steps_in_current = 0
        for episode, steps in by_group[(split, scene_id)]:
            if current and (steps_in_current + steps) * step_bytes > budget:
                plans.append(ShardPlan(len(plans), split, scene_id, scene_paths[scene_id], current,
                                       steps_in_current))
                current, steps_in_current = [], 0
            current.append(episode)
            steps_in_current += steps
        plans.append(ShardPlan(len(plans), split, scene_id, scene_paths[scene_id], current, steps_in_current))
    return plans


def rows_per_episode(recipe: Recipe) -> int:
    """How many trajectories' rows an episode gives: itself and its recovery rollouts (an estimate for shard
    sizes and progress: a rollout's length differs from the episode's, and dropped rollouts give none)."""
    recovery = recipe.recovery
    return (recovery.keep_oracle + recovery.rollouts) if recovery.enabled else 1


def plan_build(recipe: Recipe) -> BuildPlan:
    """Read and replay every episode (which validates them) and group them into shards. An episode that
    fails (its scene is missing, it has no actions, ...) stops the planning with an InputError, or with
    ``on_error: skip`` is left out and listed as ``{"episode_id", "reason"}``."""
    from .scenes import resolve_scene_path

    inputs = resolve_inputs(recipe)
    usable, skipped = [], []
    scenes: dict[str, Path | InputError] = {}
    for episode in readable_episodes(recipe, inputs, skipped):
        try:
            if episode.scene_id not in scenes:
                try:
                    scenes[episode.scene_id] = resolve_scene_path(inputs.scenes_root, episode.scene_id)
                except InputError as err:
                    scenes[episode.scene_id] = err
            if isinstance(scenes[episode.scene_id], InputError):
                raise scenes[episode.scene_id]
            usable.append((episode, len(episode_steps(episode, recipe)) * rows_per_episode(recipe)))
        except InputError as err:
            err = _naming_episode(err, episode, inputs.episodes_path)
            if recipe.on_error != "skip":
                raise err from None
            skipped.append({"episode_id": str(episode.episode_id), "reason": err.one_line()})
    if not usable:
        raise InputError(inputs.episodes_path or recipe.source, "inputs", "no episodes to build" +
                         (f" ({len(skipped)} skipped; see the first: {skipped[0]['reason']})" if skipped else ""))
    return BuildPlan(inputs, plan_shards(usable, scenes, recipe), skipped)


def _naming_episode(err: InputError, episode, file) -> InputError:
    """``err`` of ``episode``, with a field that names it, and naming ``file`` when it names no file."""
    named = err.field.startswith(("episode ", "episodes["))
    if named and err.file and err.episode_id is not None:
        return err
    field = err.field if named else f"episode {episode.episode_id}.{err.field}"
    return InputError(err.file or file, field, err.message, str(episode.episode_id))
