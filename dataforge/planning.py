"""Planning a build: read and replay every episode (which checks them), resolve their scenes, and cut them into
shards.

A shard is a deterministic group of episodes of one scene, sized by an estimate of its bytes; it is the unit
of work and of resume.

Planning streams: augmented episode sets (EnvDrop, ScaleVLN) hold hundreds of thousands of episodes, so each
episode read is checked, replayed for its step count and written, pickled, to a temporary on-disk store
(``PlanStore``: SQLite in the system's temporary folder, ``TMPDIR``); the shards are then cut in one ordered
pass over the store, and each shard's episodes are read back from it when the shard runs, or when it is
shipped to a worker process or a Ray task (a shard plan pickles as its own episodes, never the store). Memory
holds one episode and the shard list, whatever the number of episodes; the store takes about 2 KB of disk an
episode and is removed by ``BuildPlan.close``; a full ``TMPDIR`` is the OSError ENOSPC naming the store's folder.
"""
from __future__ import annotations

import dataclasses
import pickle
import sqlite3
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

from .errors import InputError
from .inputs import Inputs, readable_episodes, resolve_inputs
from .progress import format_interval, progress_bar
from .recipe import SCENE_ID_AS_WRITTEN, Recipe
from .steps import step_count
from .trajectories.split_index import disk_full_named

# Rough encoded bytes per pixel, used only to size shards before anything is rendered (measured on the demo
# house; colormapped depth is smooth and compresses far better than RGB).
_RGB_BYTES_PER_PIXEL = {"jpeg": 0.3, "webp": 0.15, "png": 1.5}
_DEPTH_BYTES_PER_PIXEL = {"jpeg": 0.1, "webp": 0.05, "png": 0.15}
_INSERT_BATCH = 1000  # episodes written to the store per transaction


@dataclass
class ShardPlan:
    """The episodes of one shard, all of one split and one scene, and that scene's mesh file. ``episodes`` is a
    list, or the shard's ``StoredEpisodes`` (read from the plan's store on each iteration; pickled as a list)."""

    index: int
    split: str
    scene_id: str
    scene_path: Path
    episodes: Iterable
    num_steps: int

    @property
    def name(self) -> str:
        return f"shard-{self.index:05d}"

    @property
    def episode_ids(self) -> list[str]:
        """The ids of the shard's episodes, in order (from the store without unpickling the episodes)."""
        if isinstance(self.episodes, StoredEpisodes):
            return self.episodes.ids()
        return [str(episode.episode_id) for episode in self.episodes]


@dataclass
class BuildPlan:
    """Every shard of a build, the resolved inputs they come from, and the episodes left out
    (``{"episode_id", "reason"}``, with ``on_error: skip``). ``close()`` (or ``with plan:``) removes the
    store its shards' episodes are read from; the shards cannot be run after it."""

    inputs: Inputs
    shards: list[ShardPlan]
    skipped: list[dict]
    store: PlanStore | None = None

    def close(self) -> None:
        if self.store is not None:
            self.store.close()

    def __enter__(self) -> BuildPlan:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class PlanStore:
    """The planned episodes of one build on disk: each episode pickled with its read order (``seq``), its
    split's rank (the order in which splits were first read), its scene id and its row count. Safe to read
    from several threads (a process pool pickles shard plans in its own thread)."""

    def __init__(self):
        self._folder = tempfile.TemporaryDirectory(prefix="dataforge-plan-")
        self._db = sqlite3.connect(Path(self._folder.name) / "plan.sqlite", check_same_thread=False)
        self._db.executescript("PRAGMA journal_mode = OFF; PRAGMA synchronous = OFF;"
                               "CREATE TABLE episode (seq INTEGER PRIMARY KEY, split INTEGER, scene TEXT, "
                               "steps INTEGER, id TEXT, data BLOB);")
        self._lock = threading.Lock()
        self._pending: list[tuple] = []
        self.count = 0

    def add(self, episode, split_rank: int, steps: int) -> None:
        self._pending.append((self.count, split_rank, episode.scene_id, steps, str(episode.episode_id),
                              pickle.dumps(episode, protocol=pickle.HIGHEST_PROTOCOL)))
        self.count += 1
        if len(self._pending) >= _INSERT_BATCH:
            self._flush()

    def _flush(self) -> None:
        with self._lock, disk_full_named(self._folder.name), self._db:
            self._db.executemany("INSERT INTO episode VALUES (?, ?, ?, ?, ?, ?)", self._pending)
        self._pending = []

    def in_shard_order(self) -> Iterator[tuple[int, str, int, int]]:
        """``(split rank, scene id, seq, steps)`` of every episode, by scene, then split rank, then read order
        (scene ids compare as ``sorted`` does: SQLite compares UTF-8 bytes, which orders as code points)."""
        self._flush()
        with self._lock, disk_full_named(self._folder.name):
            self._db.execute("CREATE INDEX IF NOT EXISTS by_group ON episode (scene, split, seq, steps)")
            rows = self._db.execute("SELECT split, scene, seq, steps FROM episode ORDER BY scene, split, seq")
        while True:
            with self._lock:
                batch = rows.fetchmany(_INSERT_BATCH)
            if not batch:
                return
            yield from batch

    def rows(self, run: StoredEpisodes, column: str) -> list:
        """The ``column`` ("id" or "data") of the episodes of ``run``, in read order."""
        with self._lock:
            return [row[0] for row in self._db.execute(
                f"SELECT {column} FROM episode WHERE scene = ? AND split = ? AND seq BETWEEN ? AND ? ORDER BY seq",
                (run.scene_id, run.split_rank, run.first_seq, run.last_seq))]

    def close(self) -> None:
        with self._lock:
            self._db.close()
        self._folder.cleanup()


@dataclass(frozen=True)
class StoredEpisodes:
    """The episodes of one shard in a ``PlanStore``: those of one split and scene read from ``first_seq`` to
    ``last_seq``; iterating unpickles them one at a time. Pickles as the list of its episodes."""

    store: PlanStore
    split_rank: int
    scene_id: str
    first_seq: int
    last_seq: int
    count: int

    def __iter__(self) -> Iterator:
        return (pickle.loads(data) for data in self.store.rows(self, "data"))

    def __len__(self) -> int:
        return self.count

    def ids(self) -> list[str]:
        return self.store.rows(self, "id")

    def __reduce__(self):
        return list, (list(self),)


def estimated_step_bytes(recipe: Recipe) -> int:
    """Estimated encoded bytes of one step row (monocular frame, panoramas now and next, history)."""
    rgb_bpp = _RGB_BYTES_PER_PIXEL[recipe.images.codec]
    depth_bpp = _DEPTH_BYTES_PER_PIXEL[recipe.images.depth_codec]
    mono = recipe.camera.width * recipe.camera.height * rgb_bpp
    pano = recipe.panorama
    pano_px = 4 * pano.face_size ** 2 if pano.format == "cubemap" else 2 * pano.equirect_height ** 2
    history = recipe.history.frames * mono if recipe.history.storage == "embed" else 0
    return int(mono + history + 2 * pano_px * (rgb_bpp + depth_bpp))


def cut_shards(in_shard_order: Iterable[tuple[int, str, int, int]], budget_bytes: int, step_bytes: int) \
        -> Iterator[tuple[int, str, int, int, int, int]]:
    """Shards of ``(split rank, scene id, seq, steps)`` rows sorted by scene, split rank and seq: each group of
    one split and scene, in that order, cut into runs of at most ``budget_bytes`` (estimated at ``step_bytes``
    a step; an episode larger than that is a shard of its own). Yields ``(split rank, scene id, first seq,
    last seq, episodes, steps)`` per shard."""
    current = None  # [split rank, scene id, first seq, last seq, episodes, steps]
    for split_rank, scene_id, seq, steps in in_shard_order:
        if current is not None and (current[:2] != [split_rank, scene_id]
                                    or (current[5] + steps) * step_bytes > budget_bytes):
            yield tuple(current)
            current = None
        if current is None:
            current = [split_rank, scene_id, seq, seq, 0, 0]
        current[3], current[4], current[5] = seq, current[4] + 1, current[5] + steps
    if current is not None:
        yield tuple(current)


def rows_per_episode(recipe: Recipe) -> int:
    """How many trajectories' rows an episode gives: itself and its recovery or closed-loop rollouts (an
    estimate for shard sizes and progress: a rollout's length differs from the episode's, and dropped rollouts
    give none)."""
    recovery = recipe.recovery
    if recipe.dagger.enabled:
        return recipe.dagger.keep_oracle + 1
    return (recovery.keep_oracle + recovery.rollouts) if recovery.enabled else 1


def plan_build(recipe: Recipe, progress: bool = False) -> BuildPlan:
    """Read and replay every episode (which validates them) and group them into shards. An episode that
    fails (its scene is missing, it has no actions, ...) stops the planning with an InputError, or with
    ``on_error: skip`` is left out and listed as ``{"episode_id", "reason"}``. Groups are by scene (its
    canonical id, sorted: the spellings of one scene's id are one group) and split (in the order read),
    episodes in file order, each cut into shards of at most ``output.shard_bytes`` (estimated): a shard holds
    one split, so that each split is a list of files (a Hugging Face split).

    ``progress``: a bar on stderr of the episodes read (and ground-truth entries indexed) from the start, then
    of the episodes cut into shards. The caller closes the plan (``with plan_build(recipe) as plan``)."""
    inputs = resolve_inputs(recipe)
    store = PlanStore()
    try:
        with _ReadProgress(progress) as read:
            skipped, scenes, splits = _store_episodes(recipe, inputs, store, read)
        if not store.count:
            raise InputError(inputs.episodes_path or recipe.source, "inputs", "no episodes to build" +
                             (f" ({len(skipped)} skipped; see the first: {skipped[0]['reason']})" if skipped else ""))
        shards: list[ShardPlan] = []
        with progress_bar("plan: shards", "episode", store.count, progress) as bar:
            for split_rank, scene_id, first, last, count, steps in cut_shards(
                    store.in_shard_order(), recipe.output.shard_bytes, estimated_step_bytes(recipe)):
                episodes = StoredEpisodes(store, split_rank, scene_id, first, last, count)
                shards.append(ShardPlan(len(shards), splits[split_rank], scene_id, scenes[scene_id], episodes,
                                        steps))
                bar.update(count)
                bar.set_postfix(shards=len(shards), refresh=False)
    except BaseException:
        store.close()
        raise
    return BuildPlan(inputs, shards, skipped, store)


def _store_episodes(recipe: Recipe, inputs: Inputs, store: PlanStore, progress: _ReadProgress) \
        -> tuple[list[dict], dict[str, Path], list[str]]:
    """Read, check and replay every episode into ``store``; returns the skipped episodes, the usable scenes'
    files by canonical id (``scenes.canonical_scene_id``, which the stored episodes carry as their
    ``scene_id``) and the splits in the order first read."""
    skipped: list[dict] = []
    located: dict[str, tuple[str, Path] | InputError] = {}  # scene id as written -> canonical id and file
    splits: dict[str, int] = {}
    for episode in readable_episodes(recipe, inputs, skipped, on_ground_truth=progress.indexed,
                                     on_read=progress.file_read):
        try:
            if episode.scene_id not in located:
                located[episode.scene_id] = _locate_scene(inputs.scenes_root, episode.scene_id)
            if isinstance(located[episode.scene_id], InputError):
                raise located[episode.scene_id]
            canonical, _ = located[episode.scene_id]
            if SCENE_ID_AS_WRITTEN in recipe.inputs.extra_columns:
                episode = dataclasses.replace(episode, scene_id=canonical,
                                              extra={**episode.extra, SCENE_ID_AS_WRITTEN: episode.scene_id})
            elif canonical != episode.scene_id:
                episode = dataclasses.replace(episode, scene_id=canonical)
            steps = step_count(episode, recipe.actions, recipe.step_rows) * rows_per_episode(recipe)
        except InputError as err:
            err = _naming_episode(err, episode, inputs.episodes_path)
            if recipe.on_error != "skip":
                raise err from None
            skipped.append({"episode_id": str(episode.episode_id), "reason": err.one_line()})
            continue
        store.add(episode, splits.setdefault(episode.split, len(splits)), steps)
        progress.read()
    return skipped, dict(v for v in located.values() if not isinstance(v, InputError)), list(splits)


def _locate_scene(scenes_root: Path, scene_id: str) -> tuple[str, Path] | InputError:
    """The canonical id and the file of the scene an episode names, or the InputError saying why there is none."""
    from .scenes import canonical_scene_id, resolve_scene_path

    try:
        path = resolve_scene_path(scenes_root, scene_id)
    except InputError as err:
        return err
    return canonical_scene_id(scenes_root, path), path


def _naming_episode(err: InputError, episode, file) -> InputError:
    """``err`` of ``episode``, with a field that names it, and naming ``file`` when it names no file."""
    named = err.field.startswith(("episode ", "episodes["))
    if named and err.file and err.episode_id is not None:
        return err
    field = err.field if named else f"episode {episode.episode_id}.{err.field}"
    return InputError(err.file or file, field, err.message, str(episode.episode_id))


class _ReadProgress:
    """The bar of episodes read, shown from the start, and below it, while a reader indexes a split's ground
    truth before its first episode (R2R-CE's and RxR-CE's do), a bar of the entries indexed. The episodes'
    count has no end, but the built-in readers tell how far into their file they are: the bar shows that
    share and the time left to read the file, at the speed since its first chunk."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._bars = ExitStack()
        self._ground_truth: ExitStack | None = None  # holds the ground-truth bar while it is shown
        self._ground_truth_bar = None
        self._file: tuple[Path, float, int] | None = None  # the file being read, when and where first told

    def __enter__(self) -> _ReadProgress:
        self._episodes = self._bars.enter_context(progress_bar("plan: read", "episode", None, self.enabled))
        return self

    def __exit__(self, *exc) -> None:
        self._close_ground_truth()
        self._bars.close()

    def indexed(self, entries: int) -> None:
        """``entries`` more ground-truth entries indexed."""
        if self._ground_truth is None:
            self._ground_truth = ExitStack()
            self._ground_truth_bar = self._ground_truth.enter_context(
                progress_bar("plan: ground truth", "entry", None, self.enabled, position=1, leave=False))
        self._ground_truth_bar.update(entries)

    def file_read(self, path: Path, bytes_read: int, file_bytes: int) -> None:
        """The reader is ``bytes_read`` bytes into the ``file_bytes`` of ``path``."""
        now = time.monotonic()
        if self._file is None or self._file[0] != path:
            self._file = (path, now, bytes_read)
        _, since, first = self._file
        share = f"{path.name} {100 * bytes_read / max(file_bytes, 1):.0f}% read"
        if bytes_read > first:
            share += f", {format_interval((now - since) * (file_bytes - bytes_read) / (bytes_read - first))} left"
        self._episodes.set_postfix_str(share, refresh=False)

    def read(self) -> None:
        """One more episode read and planned."""
        self._close_ground_truth()
        self._episodes.update()

    def _close_ground_truth(self) -> None:
        if self._ground_truth is not None:
            self._ground_truth.close()
            self._ground_truth = self._ground_truth_bar = None
