"""``build(recipe)``: plan shards from the episodes, run them on an executor, write the metadata.

A shard is a deterministic group of episodes of one scene, sized by an estimate of its bytes; it is the unit
of work and of resume. Its files are complete or absent, and a shard is done once its record
``meta/shards/<name>.json`` exists, so a rerun after a crash redoes exactly the shards without a record.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import time
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from . import __version__
from .errors import InputError
from .recipe import Recipe, load_recipe, recipe_hash
from .samples import (PoseEncoder, PoseRenderer, Timings, action_space, depth_encoding, episode_rows, episode_steps,
                      reasoning_features, step_features, task_info)
from .shards import ShardWriter, arrow_schema, file_sha256, write_json_atomic, write_text_atomic
from .prompts import REASONING_TASK

try:
    import fcntl
except ImportError:  # Windows: output folders are not locked
    fcntl = None

log = logging.getLogger(__name__)

STEPS_DIR = "data/steps"
REASONING_DIR = "data/reasoning"
# What a build writes into its output folder; removed in this order, so that a removal cut short still leaves
# meta/build.json and the folder is still recognised as a build.
BUILD_OUTPUTS = ("data", "README.md", "meta")
LOCK_WAIT_S = 10.0  # how long a build waits for another one (or a killed one's last workers) to release a folder
# Rough encoded bytes per pixel, used only to size shards before anything is rendered (measured on the demo
# house; colormapped depth is smooth and compresses far better than RGB).
_RGB_BYTES_PER_PIXEL = {"jpeg": 0.3, "webp": 0.15, "png": 1.5}
_DEPTH_BYTES_PER_PIXEL = {"jpeg": 0.1, "webp": 0.05, "png": 0.15}


@dataclass
class ShardPlan:
    """The episodes of one shard, all of one scene."""

    index: int
    scene_id: str
    episodes: list
    num_steps: int

    @property
    def name(self) -> str:
        return f"shard-{self.index:05d}"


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
    skipped_episodes: list = field(default_factory=list)

    @property
    def samples_per_second(self) -> float:
        return self.samples / self.seconds if self.seconds else 0.0


def estimated_step_bytes(recipe: Recipe) -> int:
    """Estimated encoded bytes of one step row (monocular frame, panoramas now and next, history)."""
    rgb_bpp = _RGB_BYTES_PER_PIXEL[recipe.images.codec]
    depth_bpp = _DEPTH_BYTES_PER_PIXEL[recipe.images.depth_codec]
    mono = recipe.camera.width * recipe.camera.height * rgb_bpp
    pano = recipe.panorama
    pano_px = 4 * pano.face_size ** 2 if pano.format == "cubemap" else 2 * pano.equirect_height ** 2
    history = recipe.history.frames * mono if recipe.history.storage == "embed" else 0
    return int(mono + history + 2 * pano_px * (rgb_bpp + depth_bpp))


def plan_shards(episodes_with_steps: list[tuple[object, int]], recipe: Recipe) -> list[ShardPlan]:
    """Group episodes by scene (scenes in sorted order, episodes in file order), then cut each scene's
    episodes into shards of at most ``output.shard_bytes`` (estimated)."""
    by_scene: dict[str, list[tuple[object, int]]] = {}
    for episode, steps in episodes_with_steps:
        by_scene.setdefault(episode.scene_id, []).append((episode, steps))
    budget = recipe.output.shard_bytes
    step_bytes = estimated_step_bytes(recipe)
    plans: list[ShardPlan] = []
    for scene_id in sorted(by_scene):
        current: list = []
        steps_in_current = 0
        for episode, steps in by_scene[scene_id]:
            if current and (steps_in_current + steps) * step_bytes > budget:
                plans.append(ShardPlan(len(plans), scene_id, current, steps_in_current))
                current, steps_in_current = [], 0
            current.append(episode)
            steps_in_current += steps
        plans.append(ShardPlan(len(plans), scene_id, current, steps_in_current))
    return plans


# ---------------------------------------------------------------- shards (run inside workers)

_worker_renderer: dict = {}


def _scene_for(recipe: Recipe, scene_id: str):
    """The loaded scene of ``scene_id`` (cached per process)."""
    from .scenes import get_scene, resolve_scene_path

    return get_scene(resolve_scene_path(input_location(recipe)[2], scene_id), recipe.inputs.up_axis)


def _renderer_for(recipe: Recipe, scene_id: str):
    """The worker's renderer for ``scene_id``: one scene is kept loaded per worker process."""
    from .render import create_renderer

    key = (scene_id, str(input_location(recipe)[2]), recipe.inputs.up_axis, recipe.renderer.name,
           json.dumps(recipe.renderer.settings, sort_keys=True))
    if _worker_renderer.get("key") != key:
        if "renderer" in _worker_renderer:
            _worker_renderer.pop("renderer").close()
        _worker_renderer["renderer"] = create_renderer(recipe.renderer.name, _scene_for(recipe, scene_id),
                                                       **recipe.renderer.settings)
        _worker_renderer["key"] = key
    return _worker_renderer["renderer"]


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
                          recipe.history.policy], sort_keys=True)
        if key not in self._steps:
            self._steps[key] = self._make_steps(recipe)
        return self._steps[key]

    def _make_steps(self, recipe: Recipe):
        if self.rollout is None:
            return episode_steps(self.episode, recipe)
        from .recovery import recovery_step_samples
        return recovery_step_samples(self.rollout, action_space(recipe), recipe.future_actions,
                                     recipe.history.frames, recipe.history.policy)


def recovery_config(recipe: Recipe):
    """The recovery package's config for ``recipe.recovery``."""
    from .recovery import AgentBody, RecoveryConfig

    r, agent = recipe.recovery, recipe.recovery.agent
    return RecoveryConfig(beta=r.beta, deviations=r.deviations, rollouts=r.rollouts, seed=r.seed,
                          max_steps=r.max_steps, max_burst=r.max_burst, stop_radius=r.stop_radius_m,
                          agent=AgentBody(agent.radius_m, agent.height_m, agent.max_climb_m, agent.slide))


def trajectories(recipe: Recipe, episode, scene_id: str) -> tuple[list[Trajectory], object]:
    """The trajectories whose rows ``episode`` gives: itself (unless recovery drops the oracle rows) and its
    recovery rollouts; plus the rollouts' counts (None without recovery)."""
    if not recipe.recovery.enabled:
        return [Trajectory(episode)], None
    from .recovery import recovery_rollouts

    rollouts, stats = recovery_rollouts(episode, _scene_for(recipe, scene_id), recovery_config(recipe))
    own = [Trajectory(episode)] if recipe.recovery.keep_oracle else []
    return own + [Trajectory(r.episode, r) for r in rollouts], stats


def _file_record(path: Path, out_dir: Path, rows: int) -> dict:
    return {"path": str(path.relative_to(out_dir)), "rows": rows, "bytes": path.stat().st_size,
            "sha256": file_sha256(path)}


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
    writers = [_VariantWriter(recipe, Path(out_dir), plan, t) for (recipe, out_dir), t in zip(variants, timings)]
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
                        renderer = PoseRenderer(first, _renderer_for(first, plan.scene_id), timings[0])
                    except InputError as err:
                        scene_error = err
                        raise
                made, stats = trajectories(first, episode, plan.scene_id)
                rows_per_writer, samples = [[] for _ in writers], 0
                for trajectory in made:
                    poses = [step.pose for step in trajectory.steps(first)]
                    encoded = _render_and_encode(renderer, [w.encoder for w in writers], poses)
                    for writer, rows, mine in zip(writers, rows_per_writer, encoded):
                        rows.append((trajectory, *writer.rows(trajectory, mine)))
                    samples += len(poses)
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
    return [writer.finish() for writer in writers], timings


RENDER_CHUNK = 8  # poses rendered at a time: an episode's raw renders are never all held at once


def _render_and_encode(renderer: PoseRenderer, encoders: list[PoseEncoder], poses: list) -> list[list]:
    """Each encoder's encoded poses, rendering ``RENDER_CHUNK`` poses at a time (each render shared by all)."""
    encoded: list[list] = [[] for _ in encoders]
    for start in range(0, len(poses), RENDER_CHUNK):
        rendered = renderer.render(poses[start:start + RENDER_CHUNK])
        shared: dict = {}
        for encoder, mine in zip(encoders, encoded):
            mine.extend(encoder.encode(rendered, shared))
    return encoded


class _VariantWriter:
    """The encoder and the two shard files of one variant of a shard."""

    def __init__(self, recipe: Recipe, out_dir: Path, plan: ShardPlan, timings: Timings):
        self.recipe, self.out_dir, self.plan, self.timings = recipe, out_dir, plan, timings
        self.encoder = PoseEncoder(recipe, timings)
        self.with_reasoning = REASONING_TASK.name in recipe.tasks
        self.sources: list[str] = []  # the plan's episodes that were done
        self.episodes: list[str] = []  # the episodes whose rows are in the shard (with their rollouts)
        self.skipped: list[dict] = []
        self.recovery = None

    def open(self, stack: ExitStack) -> None:
        row_group = self.recipe.output.row_group_bytes
        self.steps_path = self.out_dir / STEPS_DIR / f"{self.plan.name}.parquet"
        self.reasoning_path = self.out_dir / REASONING_DIR / f"{self.plan.name}.parquet"
        self.steps_out = stack.enter_context(
            ShardWriter(self.steps_path, arrow_schema(step_features(self.recipe)), row_group))
        self.reasoning_out = stack.enter_context(
            ShardWriter(self.reasoning_path, arrow_schema(reasoning_features(self.recipe)), row_group))

    def rows(self, trajectory: Trajectory, encoded: list):
        return episode_rows(trajectory.episode, self.recipe, trajectory.steps(self.recipe), encoded)

    def write(self, source, made: list, recovery_stats) -> None:
        """Write the rows of the plan's episode ``source``: ``made`` [(trajectory, step rows, reasoning row)]."""
        with self.timings.stage("write"):
            for trajectory, rows, reasoning in made:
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

    def finish(self) -> dict:
        record = {
            "name": self.plan.name, "index": self.plan.index, "scene_id": self.plan.scene_id,
            "sources": self.sources, "episodes": self.episodes, "skipped": self.skipped,
            "files": {"steps": _file_record(self.steps_path, self.out_dir, self.steps_out.rows),
                      "reasoning": _file_record(self.reasoning_path, self.out_dir, self.reasoning_out.rows)},
        }
        if self.recipe.recovery.enabled:
            record["recovery"] = self.recovery.to_dict() if self.recovery is not None else {}
        write_json_atomic(self.out_dir / "meta" / "shards" / f"{self.plan.name}.json", record)
        return record


# ---------------------------------------------------------------- the build (main process)

def synthetic_cache_dir() -> Path:
    """Where generated demo houses and episodes are kept: $DATAFORGE_CACHE or ~/.cache/dataforge."""
    return Path(os.environ.get("DATAFORGE_CACHE", Path.home() / ".cache" / "dataforge")) / "synthetic"


def _synthetic_bundle(synthetic) -> tuple[Path, Path]:
    """(scenes root, episodes dir) of a generated demo bundle, generating it once (atomically) if needed."""
    from .synthetic import write_demo

    name = f"seed{synthetic.seed}-episodes{synthetic.episodes}-{synthetic.up_axis}up-v{__version__}"
    root = synthetic_cache_dir() / name
    if not root.exists():
        _remove_abandoned_temps(root)
        temp = root.with_name(f".{name}.{os.getpid()}.tmp")
        shutil.rmtree(temp, ignore_errors=True)
        write_demo(temp, seed=synthetic.seed, num_episodes=synthetic.episodes, up_axis=synthetic.up_axis)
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


def input_location(recipe: Recipe) -> tuple[str, Path | None, Path]:
    """The reader format, episodes path and scenes root that ``recipe.inputs`` stands for (without
    ``inputs.scenes_root``, scene ids are relative to the current folder)."""
    inputs = recipe.inputs
    if inputs.format == "synthetic":
        scenes_root, episodes_dir = _synthetic_bundle(inputs.synthetic)
        return "r2r_ce", episodes_dir, scenes_root
    return inputs.format, inputs.path, inputs.scenes_root or Path.cwd()


BUILT_IN_FORMATS = ("r2r_ce", "rxr_ce", "jsonl")


def read_inputs(recipe: Recipe, on_invalid=None):
    """Episodes of the recipe's inputs (streamed), honouring ``inputs.episode_ids`` and ``inputs.limit``; the
    built-in readers are told the recipe's action space (``actions.forward_step_m``, ``turn_step_deg``, and
    ``tilt_step_deg`` where looks exist), the optional instruction fields ``inputs.extra_columns`` asks for and,
    when given, ``on_invalid(error)``, which receives each malformed episode's InputError instead of it
    stopping the reading."""
    from .trajectories import read_episodes
    from .trajectories.r2r_ce import OPTIONAL_INSTRUCTION_FIELDS

    inputs = recipe.inputs
    reader_format, path, _ = input_location(recipe)
    options = {"split": inputs.split}
    if reader_format in BUILT_IN_FORMATS:
        options.update(forward_step=recipe.actions.forward_step_m, turn_deg=recipe.actions.turn_step_deg)
        if on_invalid is not None:
            options["on_invalid"] = on_invalid
    if reader_format in ("rxr_ce", "jsonl"):
        options["tilt_deg"] = recipe.actions.tilt_step_deg
    if reader_format in ("r2r_ce", "rxr_ce"):
        options["instruction_fields"] = [c for c in inputs.extra_columns if c in OPTIONAL_INSTRUCTION_FIELDS]
    if reader_format == "rxr_ce":
        options.update(role=inputs.role, languages=inputs.languages)
    wanted = set(map(str, inputs.episode_ids)) if inputs.episode_ids else None
    count = 0
    for episode in read_episodes(reader_format, path, **options):
        if wanted is not None and str(episode.episode_id) not in wanted:
            continue
        if inputs.limit is not None and count >= inputs.limit:
            return
        count += 1
        yield episode


def _readable_episodes(recipe: Recipe, skipped: list[dict]):
    """``read_inputs``, its errors naming a file: the recipe's for the reader's own options (its format, ...).
    With on_error: skip, episodes that a built-in reader rejects are appended to ``skipped``; a custom reader
    stops at the first one, which then cannot be skipped."""
    def skip(err: InputError) -> None:
        # fields read `episodes[3] (episode_id=457).start_rotation` or, in ground truth, `["457"].actions[0]`
        found = re.search(r'\(episode_id=([^)]*)\)|^\["([^"]*)"\]', err.field)
        episode_id = next(g for g in found.groups() if g is not None) if found else err.field
        skipped.append({"episode_id": episode_id, "reason": err.one_line()})

    try:
        yield from read_inputs(recipe, on_invalid=skip if recipe.on_error == "skip" else None)
    except InputError as err:
        if not err.file:
            raise InputError(recipe.source, f"inputs.{err.field}" if err.field else "inputs", err.message) from None
        if recipe.on_error != "skip" or recipe.inputs.format in BUILT_IN_FORMATS:
            raise
        raise InputError(err.file, err.field, f"{err.message} (on_error: skip cannot skip an episode that a "
                                              "custom reader rejects)") from None


def _rows_per_episode(recipe: Recipe) -> int:
    """How many trajectories' rows an episode gives: itself and its recovery rollouts (an estimate for shard
    sizes and progress: a rollout's length differs from the episode's, and dropped rollouts give none)."""
    recovery = recipe.recovery
    return (recovery.keep_oracle + recovery.rollouts) if recovery.enabled else 1


def plan_build(recipe: Recipe) -> tuple[list[ShardPlan], list[dict]]:
    """Read and replay every episode (which validates them) and group them into shards. An episode that
    fails (its scene is missing, it has no actions, ...) stops the planning with an InputError, or with
    ``on_error: skip`` is left out and listed as ``{"episode_id", "reason"}``."""
    from .scenes import resolve_scene_path

    usable, skipped = [], []
    _, episodes_path, scenes_root = input_location(recipe)
    scene_errors: dict[str, InputError | None] = {}
    for episode in _readable_episodes(recipe, skipped):
        try:
            if episode.scene_id not in scene_errors:
                try:
                    resolve_scene_path(scenes_root, episode.scene_id)
                    scene_errors[episode.scene_id] = None
                except InputError as err:
                    scene_errors[episode.scene_id] = err
            if scene_errors[episode.scene_id] is not None:
                raise scene_errors[episode.scene_id]
            usable.append((episode, len(episode_steps(episode, recipe)) * _rows_per_episode(recipe)))
        except InputError as err:
            err = _naming_episode(err, episode, episodes_path)
            if recipe.on_error != "skip":
                raise err from None
            skipped.append({"episode_id": str(episode.episode_id), "reason": err.one_line()})
    if not usable:
        raise InputError(episodes_path or recipe.source, "inputs", "no episodes to build" +
                         (f" ({len(skipped)} skipped; see the first: {skipped[0]['reason']})" if skipped else ""))
    return plan_shards(usable, recipe), skipped


def _naming_episode(err: InputError, episode, file) -> InputError:
    """``err`` with a field that names ``episode``, and naming ``file`` when it names no file."""
    named = err.field.startswith(("episode ", "episodes["))
    if named and err.file:
        return err
    field = err.field if named else f"episode {episode.episode_id}.{err.field}"
    return InputError(err.file or file, field, err.message)


def _naming_file(err: InputError, file) -> InputError:
    """``err``, naming ``file`` when it names no file (a renderer setting, say, names only its field)."""
    return err if err.file else InputError(file, err.field, err.message)


def input_fingerprint(recipe: Recipe) -> str:
    """sha256 over the episode files the build reads (a file, or a folder's files named after the split), so a
    resumed build notices input files that changed since the interrupted run. The recipe hash covers the rest."""
    _, path, _ = input_location(recipe)
    if path is None or not Path(path).exists():
        return ""
    path = Path(path)
    files = [path] if path.is_file() else sorted(
        f for f in path.rglob("*") if f.is_file() and f.name.startswith(recipe.inputs.split))
    digest = hashlib.sha256()
    for file in files:
        digest.update(str(file.relative_to(path) if file != path else file.name).encode())
        digest.update(file_sha256(file).encode())
    return digest.hexdigest()


def _recorded_build(build_file: Path) -> dict:
    try:
        recorded = json.loads(build_file.read_text())
        return recorded if isinstance(recorded, dict) else {}
    except (OSError, ValueError):
        return {}


def write_build_file(out_dir: Path, digest: str, inputs: str) -> None:
    """meta/build.json: what the folder is being built from (recipe hash, input fingerprint)."""
    write_json_atomic(out_dir / "meta" / "build.json",
                      {"recipe_hash": digest, "inputs": inputs, "dataforge": __version__})


def prepare_output_dir(out_dir: Path, digest: str, overwrite: bool, inputs: str = "") -> bool:
    """Prepare ``out_dir``; True when it already holds (part of) a build of this recipe and these inputs,
    to resume.

    A folder that holds a build of another recipe is replaced only with ``overwrite``; a folder that is not
    empty and holds no build (no meta/build.json) is never touched.
    """
    build_file = out_dir / "meta" / "build.json"
    if build_file.exists():
        recorded = _recorded_build(build_file)
        previous = str(recorded.get("recipe_hash", "")) or None
        if previous == digest and not overwrite:
            if recorded.get("inputs", "") != inputs:
                raise InputError(out_dir, "inputs", "the episode files changed since this folder was built; "
                                                    "pass --overwrite to rebuild it from the new files")
            return True
        if not overwrite:
            what = "a dataset" if (out_dir / "meta" / "manifest.json").exists() else "an unfinished build"
            source = f"recipe hash {previous[:12]}" if previous else "unreadable meta/build.json"
            raise InputError(out_dir, "output.dir", f"holds {what} of another recipe ({source}; this one is "
                                                    f"{digest[:12]}); pass --overwrite to replace it")
        remove_build_files(out_dir)
    elif out_dir.exists() and any(out_dir.iterdir()):
        raise InputError(out_dir, "output.dir", "exists, is not empty and holds no dataforge build "
                                                "(no meta/build.json); choose another folder")
    return False


def remove_build_files(out_dir: Path) -> None:
    """Delete what a build wrote into ``out_dir`` (data/, README.md, meta/), nothing else."""
    for name in BUILD_OUTPUTS:
        target = out_dir / name
        if target.is_dir():
            shutil.rmtree(target)
        else:
            target.unlink(missing_ok=True)


def remove_stale_temps(out_dir: Path) -> None:
    """Delete hidden temporary files that a killed build left (their shards have no record and are redone)."""
    for temp in list(out_dir.rglob(".*.tmp")):
        temp.unlink(missing_ok=True)


def done_records(out_dir: Path, plans: list[ShardPlan]) -> dict[str, dict]:
    """Records of the shards of ``plans`` that an earlier run finished: a readable record of the same episodes,
    and both files there with the recorded sizes. Every other shard is redone."""
    done = {}
    for plan in plans:
        record = _read_record(out_dir / "meta" / "shards" / f"{plan.name}.json")
        if record is not None and _record_matches(record, plan, out_dir):
            done[plan.name] = record
    return done


def _read_record(path: Path) -> dict | None:
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _record_matches(record: dict, plan: ShardPlan, out_dir: Path) -> bool:
    try:
        recorded = record["sources"] + [s["episode_id"] for s in record["skipped"]]
        files = list(record["files"].values())
        sizes_ok = all(_size(out_dir / f["path"]) == f["bytes"] for f in files) and len(files) == 2
    except (KeyError, TypeError, AttributeError):
        return False
    return sizes_ok and sorted(recorded) == sorted(str(e.episode_id) for e in plan.episodes)


def _size(path: Path) -> int | None:
    try:
        return path.stat().st_size
    except OSError:
        return None


def dataset_hash(records: list[dict]) -> str:
    """Content hash of a dataset: sha256 over its shards' file hashes in shard order."""
    h = hashlib.sha256()
    for record in sorted(records, key=lambda r: r["index"]):
        for kind in sorted(record["files"]):
            h.update(record["files"][kind]["sha256"].encode())
    return h.hexdigest()


def _outermost_missing(path: Path) -> Path | None:
    """The outermost folder of ``path`` (itself or a parent) that does not exist; None when ``path`` exists."""
    missing = None
    for folder in [path, *path.parents]:
        if folder.exists():
            break
        missing = folder
    return missing


def _remove_created(out_dir: Path, created: Path | None) -> None:
    """Undo a failed fresh build: remove the folders it created, or what it wrote into a folder that was there."""
    if created is not None:
        shutil.rmtree(created, ignore_errors=True)
    else:
        remove_build_files(out_dir)


@contextmanager
def output_lock(out_dir: Path):
    """Create ``out_dir`` if needed and hold an exclusive lock on it while the block runs.

    Forked workers share the lock, so the folder of a killed build stays locked until its last worker is
    gone. InputError when another build holds it for more than ``LOCK_WAIT_S`` seconds.
    """
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(out_dir, "output.dir", f"cannot create the folder: {err.strerror or err}") from None
    if fcntl is None:
        yield
        return
    fd = os.open(out_dir, os.O_RDONLY)
    try:
        deadline = time.monotonic() + LOCK_WAIT_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise InputError(out_dir, "output.dir", "another dataforge build is writing to this "
                                                            "folder") from None
                time.sleep(0.1)
            except OSError as err:  # a file system without locks (some network mounts)
                log.warning("cannot lock %s (%s); make sure no other build writes to it", out_dir, err.strerror)
                break
        yield
    finally:
        os.close(fd)


def build(recipe_or_path, *, out: str | Path | None = None, workers: int | None = None, limit: int | None = None,
          executor: str | None = None, address: str | None = None, overwrite: bool = False,
          progress: bool = True) -> BuildSummary:
    """Build the dataset a recipe describes; arguments override the recipe's output.dir, workers, limit and
    executor. Returns a summary with counts, time per stage and the content hash.

    Every episode is read and checked before anything is written. A rerun on the folder of an interrupted
    build of the same recipe keeps its finished shards and redoes the rest; bad input found while rendering
    (a broken mesh, say) raises InputError after removing what this build created.
    """
    recipe = recipe_or_path if isinstance(recipe_or_path, Recipe) else load_recipe(recipe_or_path)
    recipe = recipe.with_overrides(out=out, workers=workers, limit=limit, executor=executor)
    started = time.perf_counter()
    plans, skipped = plan_build(recipe)
    out_dir = Path(recipe.output.dir)
    digest = recipe_hash(recipe)
    inputs = input_fingerprint(recipe)
    created = _outermost_missing(out_dir)
    with output_lock(out_dir):
        resuming = prepare_output_dir(out_dir, digest, overwrite, inputs)
        try:
            write_build_file(out_dir, digest, inputs)
            records, timings, todo = _run_plans(recipe, out_dir, plans, resuming, progress and recipe.progress,
                                                address)
            _check_not_empty(recipe, records)
        except InputError as err:
            if not resuming:
                _remove_created(out_dir, created)
            named = _naming_file(err, recipe.source)
            if named is err:
                raise
            raise named from err
        summary = finish_dataset(recipe, out_dir, records, skipped, digest)
    seconds = time.perf_counter() - started
    return BuildSummary(out_dir=out_dir, samples=summary["counts"]["steps"], episodes=summary["counts"]["episodes"],
                        shards=len(plans), shards_skipped_done=len(plans) - len(todo), seconds=seconds,
                        timings=timings.seconds, content_hash=summary["content_hash"],
                        skipped_episodes=summary["skipped_episodes"])


def _check_not_empty(recipe: Recipe, records: list[dict]) -> None:
    """With on_error: skip, a build in which every episode failed is an error, not an empty dataset."""
    if not any(r["files"]["steps"]["rows"] for r in records):
        reasons = [s["reason"] for r in records for s in r["skipped"]]
        raise InputError(recipe.source, "inputs", "every episode failed" +
                         (f"; the first: {reasons[0]}" if reasons else ""))


def _run_plans(recipe: Recipe, out_dir: Path, plans: list[ShardPlan], resuming: bool, progress: bool,
               address: str | None) -> tuple[list[dict], Timings, list[ShardPlan]]:
    """Run the shards of ``plans`` not finished yet; returns every shard's record (in plan order), the time
    per stage and the shards that ran."""
    from .executors import run_shards

    done = {}
    if resuming:
        remove_stale_temps(out_dir)
        done = done_records(out_dir, plans)
    todo = [p for p in plans if p.name not in done]
    timings = Timings()
    for (record,), (shard_timings,) in run_shards([(recipe, out_dir)], todo, sum(p.num_steps for p in todo),
                                                  progress=progress, address=address):
        done[record["name"]] = record
        timings.add(shard_timings)
    return [done[p.name] for p in plans], timings, todo


def _recovery_totals(records: list[dict]) -> dict:
    """The shards' recovery counts added up (``dropped`` per reason)."""
    totals: dict = {}
    for record in records:
        for key, value in record.get("recovery", {}).items():
            if isinstance(value, dict):
                merged = totals.setdefault(key, {})
                for reason, count in value.items():
                    merged[reason] = merged.get(reason, 0) + count
            else:
                totals[key] = totals.get(key, 0) + value
    return totals


def finish_dataset(recipe: Recipe, out_dir: Path, records: list[dict], skipped: list[dict], digest: str,
            variant: dict | None = None) -> dict:
    """Write meta/manifest.json, meta/info.json and the dataset card; returns the manifest."""
    from .card import dataset_card

    all_skipped = skipped + [s for r in records for s in r["skipped"]]
    manifest = {
        "content_hash": dataset_hash(records),
        "recipe_hash": digest,
        "counts": {"shards": len(records),
                   "episodes": sum(len(r["episodes"]) for r in records),
                   "steps": sum(r["files"]["steps"]["rows"] for r in records),
                   "reasoning": sum(r["files"]["reasoning"]["rows"] for r in records)},
        "skipped_episodes": all_skipped,
        "shards": records,
    }
    info = {
        "dataforge_version": __version__,
        "name": recipe.name,
        "recipe": recipe.to_dict(),
        "recipe_hash": digest,
        "content_hash": manifest["content_hash"],
        "counts": manifest["counts"],
        "tables": {
            "steps": {"path": f"{STEPS_DIR}/*.parquet",
                      "features": {f.name: f.to_info() for f in step_features(recipe)}},
            "reasoning": {"path": f"{REASONING_DIR}/*.parquet",
                          "features": {f.name: f.to_info() for f in reasoning_features(recipe)}},
        },
        "tasks": task_info(recipe),
        "panorama": {"format": recipe.panorama.format,
                     "faces": ["left", "front", "right", "back"] if recipe.panorama.format == "cubemap" else
                     ["equirect"],
                     "depth": "z-depth per face" if recipe.panorama.format == "cubemap" else
                     "euclidean range along each pixel's ray"},
        "depth_encoding": depth_encoding(recipe).to_dict(),
        "conventions": {"frame": "Habitat: Y up, -Z forward at yaw 0, a left turn is +yaw",
                        "quaternion": "[x, y, z, w]", "units": "metres, radians"},
    }
    if variant:
        info["variant"] = variant
    if recipe.recovery.enabled:
        totals = _recovery_totals(records)
        manifest["recovery"] = info["recovery"] = {"config": recipe.to_dict()["recovery"], "counts": totals}
    write_json_atomic(out_dir / "meta" / "manifest.json", manifest)
    write_json_atomic(out_dir / "meta" / "info.json", info)
    write_text_atomic(out_dir / "README.md", dataset_card(info))
    return manifest
