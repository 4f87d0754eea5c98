"""Export to a LeRobot v3.0 dataset: one LeRobot frame per merged step, read by ``LeRobotDataset``.

Follows huggingface/lerobot v0.4.4 (8fff0fde7c79f23a93d845d1a50e985de01f8b8a, the release `pip install
lerobot` gives), src/lerobot/datasets/:
- lerobot_dataset.py ``LeRobotDatasetMetadata.load_metadata``: meta/info.json (``codebase_version`` "v3.0",
  checked), meta/tasks.parquet read with ``pd.read_parquet`` and indexed by task string (``tasks.iloc[i].name``
  is task i's text), meta/episodes/chunk-*/file-*.parquet (``episode_index``, ``tasks``, ``length``,
  ``data/chunk_index``, ``data/file_index``, ``dataset_from_index``, ``dataset_to_index``,
  ``meta/episodes/*``; columns ``stats/*`` are optional), meta/stats.json (optional, read as numpy arrays).
- ``LeRobotDataset.load_hf_dataset``: ``datasets.Dataset.from_parquet`` of data/*/*.parquet with the features of
  info.json (utils.py ``get_hf_features_from_features``: dtype "image" is ``datasets.Image()``, shape (1,) a
  ``Value``, shape (n,) a ``Sequence`` of length n); ``__getitem__`` adds ``task``.
- utils.py ``DEFAULT_FEATURES`` (timestamp float32, frame_index, episode_index, index, task_index int64),
  ``DEFAULT_DATA_PATH``, ``create_empty_dataset_info``; compute_stats.py: image stats per channel in [0, 1]
  with shape (3, 1, 1), every stat with min, max, mean, std, count, q01, q10, q50, q90, q99.

A LeRobot frame per primitive action where the build has the frames table (frame f: the pose after f
primitive actions, ``action`` the primitive taken there, the final stop at the last frame), else per steps row
(``action`` the merged action taken at the step, ``action.amount`` its centimetres or degrees, 0 for stop).
``action`` is the integer action id (int64, not float, so that LeRobot's normalisation can leave it alone),
named in info.json's feature (``labels``: id i is ``labels[i]``): 0 stop, 1 forward, 2 left, 3 right,
4 look up, 5 look down. ``observation.images.rgb`` is the frame (its stored bytes), ``observation.state``
[x, y, z, yaw] (metres, radians, Habitat frame), ``observation.images.depth`` the monocular depth where the
frames table has it (16-bit PNG, millimetres, its stored bytes; LeRobot decodes it as an image). A task is an
instruction; ``fps`` is a setting (``--fps``, default 1: a step has no duration), ``timestamp`` is the frame
index / fps. Episodes keep their dataforge ids (``split``, ``scene_id``, ``episode_id``, ``trajectory_id``) as
extra columns of meta/episodes, and info.json's ``splits`` maps each split to its range of episode indices.
Stats are exact over every frame (images from per-channel histograms of all pixels) rather than LeRobot's
sample; depth images have no stats (LeRobot's image stats are of RGB in [0, 1]).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..description import DatasetDescription
from ..errors import InputError
from ..images import decode_image
from ..progress import progress_bar
from .rows import (check_fps, count_rows, episodes, frame_yaw, primitive_taken, require_columns, step_order,
                   table_files)

CODEBASE_VERSION = "v3.0"
FPS = 1  # frames per second: LeRobot's info.json holds an integer
CHUNKS_SIZE = 1000  # files per chunk folder (lerobot DEFAULT_CHUNK_SIZE)
DATA_FILE_MB = 100  # a data file is closed after the episode that takes it past this (DEFAULT_DATA_FILE_SIZE_IN_MB)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
STEP_COLUMNS = ("rgb", "position", "yaw", "actions", "sample_id")
FRAME_COLUMNS = ("rgb", "position", "rotation", "action", "sample_id")
DEPTH_COLUMN = "depth_mm"  # table frames' monocular depth, where the build has it (depth.raw_mm)
ACTION_NAMES = ("stop", "forward", "left", "right", "look_up", "look_down")  # the id is the index
ACTION_IDS = {name: i for i, name in enumerate(ACTION_NAMES)}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
IMAGE_KEY = "observation.images.rgb"
DEPTH_KEY = "observation.images.depth"
AMOUNT_KEY = "action.amount"
IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
_SCALAR = {"dtype": None, "shape": [1], "names": None}
_INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def features(height: int, width: int, per_primitive: bool = False, depth: bool = False) -> dict:
    """info.json's features: each with dtype, shape and names (``action`` also ``labels``: id i is ``labels[i]``)."""
    image = {"shape": [height, width, 3], "names": ["height", "width", "channels"]}
    return {
        IMAGE_KEY: {"dtype": "image", **image},
        **({DEPTH_KEY: {"dtype": "image", "shape": [height, width, 1], "names": ["height", "width", "channels"]}}
           if depth else {}),
        "observation.state": {"dtype": "float32", "shape": [4], "names": ["x", "y", "z", "yaw"]},
        # names per dimension, as LeRobot's features have them; labels: the action of each id
        "action": {"dtype": "int64", "shape": [1], "names": ["action_id"], "labels": list(ACTION_NAMES)},
        **({} if per_primitive else {AMOUNT_KEY: {**_SCALAR, "dtype": "float32"}}),
        "timestamp": {**_SCALAR, "dtype": "float32"},
        **{name: {**_SCALAR, "dtype": "int64"} for name in _INDEX_COLUMNS[1:]},
    }


def data_schema(per_primitive: bool, depth: bool) -> pa.Schema:
    return pa.schema([
        (IMAGE_KEY, IMAGE_TYPE), *([(DEPTH_KEY, IMAGE_TYPE)] if depth else []),
        ("observation.state", pa.list_(pa.float32(), 4)), ("action", pa.int64()),
        *([] if per_primitive else [(AMOUNT_KEY, pa.float32())]), ("timestamp", pa.float32()),
        *[(name, pa.int64()) for name in _INDEX_COLUMNS[1:]],
    ])


def export(dataset_dir: Path, description: DatasetDescription, out_dir: Path, progress: bool,
           fps: int = FPS) -> str:
    check_fps(fps)
    per_primitive = "frames" in description.tables
    table, order = ("frames", "frame_index") if per_primitive else ("steps", step_order(description))
    columns = FRAME_COLUMNS if per_primitive else STEP_COLUMNS
    require_columns(dataset_dir, description, table, columns, "lerobot")
    depth = per_primitive and DEPTH_COLUMN in description.tables["frames"].features
    columns += (DEPTH_COLUMN,) if depth else ()
    camera = description.recipe["camera"]
    shape = (camera["height"], camera["width"], 3)
    schema = data_schema(per_primitive, depth)
    files = table_files(dataset_dir, description, table)
    writer = _DataWriter(out_dir, schema)
    tasks: dict[str, int] = {}
    episode_rows, stats, split_ranges = [], _Stats(), {}
    with progress_bar("export lerobot", "row", count_rows(files), progress) as bar, writer:
        for episode in episodes(dataset_dir, description, table, columns, order, bar):
            index = len(episode_rows)
            task = tasks.setdefault(episode.rows[0]["instruction"], len(tasks))
            values = [_frame_values(episode, t, per_primitive) for t in range(len(episode.rows))]
            frames = _frames(episode, values, order, index, writer.frames, task, shape, stats, schema, fps)
            chunk, file = writer.write(frames)
            first = episode.rows[0]
            episode_rows.append({
                "episode_index": index, "tasks": [first["instruction"]], "length": len(episode.rows),
                "data/chunk_index": chunk, "data/file_index": file,
                "dataset_from_index": writer.frames - len(episode.rows), "dataset_to_index": writer.frames,
                "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                **{key: first[key] for key in ("split", "scene_id", "episode_id", "trajectory_id")}})
            _extend_range(split_ranges, first["split"], index, episode.file)
    _write_meta(out_dir, features(shape[0], shape[1], per_primitive, depth), tasks, episode_rows, stats,
                split_ranges, writer.frames, fps)
    unit = "primitive action" if per_primitive else "merged step"
    return (f"LeRobot v3.0 dataset: {writer.frames} frames (one per {unit}), {len(episode_rows)} episodes, "
            f"{len(tasks)} tasks")


def _frame_values(episode, t: int, per_primitive: bool) -> dict:
    """The state and action of row ``t`` of ``episode``: per primitive, the primitive taken at frame t (the
    action that led to frame t + 1; the final stop at the last frame), else the merged action and its amount."""
    row = episode.rows[t]
    if per_primitive:
        return {"observation.state": [*row["position"], frame_yaw(episode, t)], "action": primitive_taken(episode, t)}
    label = row["actions"][0]
    if label["kind"] not in ACTION_IDS:
        raise InputError(episode.file, f"{row['sample_id']}.actions", f"unknown action {label['kind']!r}")
    return {"observation.state": [*row["position"], row["yaw"]], "action": ACTION_IDS[label["kind"]],
            AMOUNT_KEY: label["amount"] or 0.0}


def _frames(episode, values: list[dict], order: str, episode_index: int, start: int, task: int, shape: tuple,
            stats: "_Stats", schema: pa.Schema, fps: int) -> pa.Table:
    """The episode's LeRobot frames (rows of ``schema``) from their state and action ``values``, numbered by
    column ``order``, global indices from ``start``; adds them to ``stats``."""
    columns = {name: [] for name in schema.names}
    for row, value in zip(episode.rows, values):
        data = row["rgb"]["bytes"]
        pixels = frame_pixels(data, shape, episode.file, row["sample_id"])
        value = {**value, IMAGE_KEY: {"bytes": data, "path": None},
                 "timestamp": row[order] / fps, "frame_index": row[order], "episode_index": episode_index,
                 "index": start + row[order], "task_index": task}
        if DEPTH_KEY in columns:
            value[DEPTH_KEY] = {"bytes": row[DEPTH_COLUMN]["bytes"], "path": None}
        for name in schema.names:
            columns[name].append(value[name])
        stats.add_image(pixels)
    table = pa.table(columns, schema=schema)
    stats.add_numbers(table)
    return table


def frame_pixels(data: bytes, shape: tuple, file: Path, sample_id: str) -> np.ndarray:
    try:
        pixels = decode_image(data)
    except ValueError as err:
        raise InputError(file, f"{sample_id}.rgb", str(err)) from None
    if pixels.shape != shape:
        raise InputError(file, f"{sample_id}.rgb", f"image is {pixels.shape}, the recipe's camera {shape}")
    return pixels


def _extend_range(ranges: dict, split: str, index: int, file: Path) -> None:
    """Grow ``split``'s range [start, stop) of episode indices by ``index``; InputError when the split's
    episodes are not together (LeRobot's ``splits`` are ranges)."""
    start, stop = ranges.get(split, (index, index))
    if stop != index:
        raise InputError(file, "split", f"the episodes of split {split!r} are not together")
    ranges[split] = (start, index + 1)


class _DataWriter:
    """data/chunk-CCC/file-FFF.parquet, a new file once one passes DATA_FILE_MB; ``frames`` written so far."""

    def __init__(self, out_dir: Path, schema: pa.Schema):
        self.out_dir, self.schema, self.frames, self._number, self._bytes = out_dir, schema, 0, -1, 0
        self._writer: pq.ParquetWriter | None = None

    def write(self, table: pa.Table) -> tuple[int, int]:
        """Write ``table`` (one episode); its (chunk_index, file_index)."""
        if self._writer is None:
            self._number += 1
            path = self.out_dir / DATA_PATH.format(**self._indices())
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, self.schema, compression="snappy")
            self._bytes = 0
        self._writer.write_table(table)
        self.frames += len(table)
        self._bytes += table.nbytes
        indices = self._indices()
        if self._bytes >= DATA_FILE_MB * 1_000_000:
            self.close()
        return indices["chunk_index"], indices["file_index"]

    def _indices(self) -> dict:
        return {"chunk_index": self._number // CHUNKS_SIZE, "file_index": self._number % CHUNKS_SIZE}

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def column_values(table: pa.Table, name: str) -> np.ndarray:
    """(rows, n) float64: column ``name`` of ``table``, a number or a fixed-size list of n per row."""
    column = table.column(name).combine_chunks()
    return np.asarray(column.flatten() if pa.types.is_fixed_size_list(column.type) else column,
                      dtype=np.float64).reshape(len(table), -1)


class _Stats:
    """Exact stats of every frame: the numeric columns' values, per-channel pixel histograms."""

    def __init__(self):
        self.numbers: dict[str, list[np.ndarray]] = {}
        self.histogram = np.zeros((3, 256), np.int64)
        self.images = 0

    def add_image(self, pixels: np.ndarray) -> None:
        for c in range(3):
            self.histogram[c] += np.bincount(pixels[..., c].ravel(), minlength=256)
        self.images += 1

    def add_numbers(self, table: pa.Table) -> None:
        for name in table.column_names:
            if pa.types.is_struct(table.schema.field(name).type):  # images
                continue
            self.numbers.setdefault(name, []).append(column_values(table, name))

    def to_dict(self) -> dict:
        stats = {IMAGE_KEY: _histogram_stats(self.histogram, self.images)}
        for name, parts in self.numbers.items():
            values = np.concatenate(parts)
            stats[name] = {"min": values.min(0), "max": values.max(0), "mean": values.mean(0),
                           "std": values.std(0), "count": [len(values)],
                           **{_quantile_key(q): np.quantile(values, q, axis=0) for q in QUANTILES}}
        return {name: {k: np.asarray(v).tolist() for k, v in s.items()} for name, s in stats.items()}


def _histogram_stats(histogram: np.ndarray, images: int) -> dict:
    """Per-channel stats in [0, 1], each of shape (3, 1, 1), of the pixels counted in ``histogram`` (3, 256):
    exact, as ``np.quantile``'s linear interpolation over every pixel would give."""
    levels = np.arange(256, dtype=np.float64) / 255.0
    n = histogram.sum(1)
    mean = (histogram * levels).sum(1) / n
    std = np.sqrt(np.maximum((histogram * levels ** 2).sum(1) / n - mean ** 2, 0.0))
    present = histogram > 0
    stats = {"min": levels[present.argmax(1)], "max": levels[255 - present[:, ::-1].argmax(1)],
             "mean": mean, "std": std}
    for q in QUANTILES:
        stats[_quantile_key(q)] = np.array([_rank_value(histogram[c], levels, q) for c in range(3)])
    return {**{k: v.reshape(3, 1, 1) for k, v in stats.items()}, "count": np.array([images])}


def _rank_value(counts: np.ndarray, levels: np.ndarray, q: float) -> float:
    """The q-quantile (linear interpolation between ranks) of the values ``levels`` counted ``counts`` times."""
    cumulative = np.cumsum(counts)
    position = q * (cumulative[-1] - 1)
    lo, frac = int(np.floor(position)), position - np.floor(position)
    below, above = (levels[np.searchsorted(cumulative, r, side="right")] for r in (lo, min(lo + 1, cumulative[-1] - 1)))
    return below + frac * (above - below)


def _quantile_key(q: float) -> str:
    return f"q{int(round(q * 100)):02d}"


def _write_meta(out_dir: Path, features: dict, tasks: dict, episode_rows: list, stats: "_Stats",
                split_ranges: dict, frames: int, fps: int) -> None:
    """meta/: info.json, stats.json, episodes and tasks."""
    meta = out_dir / "meta"
    (meta / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": None, "total_episodes": len(episode_rows),
        "total_frames": frames, "total_tasks": len(tasks), "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB, "video_files_size_in_mb": 200, "fps": fps,
        "splits": {split: f"{start}:{stop}" for split, (start, stop) in split_ranges.items()},
        "data_path": DATA_PATH, "video_path": None, "features": features,
    }
    (meta / "info.json").write_text(json.dumps(info, indent=4) + "\n")
    (meta / "stats.json").write_text(json.dumps(stats.to_dict(), indent=4) + "\n")
    pq.write_table(pa.Table.from_pylist(episode_rows), out_dir / EPISODES_PATH)
    pq.write_table(_tasks_table(tasks), meta / "tasks.parquet")


def _tasks_table(tasks: dict[str, int]) -> pa.Table:
    """meta/tasks.parquet as pandas writes a DataFrame ``{"task_index": ...}`` indexed by the task strings
    (lerobot ``save_episode_tasks``), without needing pandas: the index is column ``__index_level_0__`` named
    in the "pandas" schema metadata, so ``pd.read_parquet`` restores it."""
    table = pa.table({"task_index": pa.array(list(tasks.values()), pa.int64()),
                      "__index_level_0__": pa.array(list(tasks), pa.string())})
    pandas_meta = {
        "index_columns": ["__index_level_0__"], "column_indexes": [],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                     "numpy_type": "object", "metadata": None}],
        "creator": {"library": "dataforge", "version": ""}, "pandas_version": "2.0.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
