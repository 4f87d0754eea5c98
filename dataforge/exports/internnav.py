"""Export to InternNav's VLN trajectories: LeRobot v2.1 folders per scene, a row per primitive action, read by
``LerobotAsLmdb`` (and through it ``CMALerobotDataset``).

Follows InternRobotics/InternNav at e0fa33a8e0dabe5333788f0f59bd492a8c5a7a18:
- internnav/utils/lerobot_as_lmdb.py, ``LerobotAsLmdb``: ``get_all_keys`` lists ``<root>/<dataset>/<scene>/
  data/chunk-CCC/episode_EEEEEE.parquet`` as keys ``<scene>_<CCC>_<EEEEEE>``; ``get_data_by_key`` finds the
  first dataset folder holding the scene, reads the parquet's columns ``observation.camera_position``,
  ``.camera_orientation``, ``.camera_yaw``, ``.robot_position``, ``.robot_orientation``, ``.robot_yaw``,
  ``.progress``, ``.step`` and ``.action``, the episode's task range from meta/episodes_stats.jsonl (its line
  with ``episode_index``, then ``task_index: {min, max}`` at the top level), the tasks in that range from
  meta/tasks.jsonl (``task_index``, and ``finish_status``, ``fail_reason``), and ``np.load`` of
  ``videos/chunk-CCC/observation.images.rgb/episode_EEEEEE.npy`` and ``.../observation.images.depth/...``.
- internnav/dataset/cma_lerobot_dataset.py ``CMALerobotDataset`` and internnav/dataset/base.py
  ``_create_new_data``: ``gt_actions`` is ``action`` (the action taken at each row, the stop last),
  ``prev_actions`` ``[0] + action[:-1]``; depth (N, H, W) gains a channel; the instruction is the task's
  ``instruction_text`` (with a BERT tokenizer) or ``instruction_tokens``; trajectories whose
  ``finish_status`` is not "success" are filtered.
  (internnav/utils/loader.py, an older copy, splits keys on "_" and so needs scene names without one.)

Layout, per split (each one a root for ``LerobotAsLmdb``), ``<name>`` the dataset's name:

    <split>/<name>/<scene>/meta/{info.json, tasks.jsonl, episodes.jsonl, episodes_stats.jsonl}
    <split>/<name>/<scene>/data/chunk-000/episode_000000.parquet
    <split>/<name>/<scene>/videos/chunk-000/observation.images.rgb/episode_000000.npy    (T, H, W, 3) uint8
    <split>/<name>/<scene>/videos/chunk-000/observation.images.depth/episode_000000.npy  (T, H, W) float32

One row per frame of table frames (the pose after each primitive action); the build needs table frames with
the monocular depth (``depth.raw_mm: true``). What InternNav's writer leaves undefined, and what this export
chose (docs/exports.md): positions in metres in the Habitat frame (Y up, -Z forward), not converted to a Z-up
world; quaternions [x, y, z, w]; yaw in radians about +Y (a left turn is +yaw), in [-pi, pi); the camera is
``camera.sensor_height_m`` above the robot base and pitched ``camera.pitch_deg``; ``progress`` the fraction of
the episode's primitive actions taken (frame f of T: f / (T - 1), 1 at the stop); ``step`` the frame index;
depth in metres, 0 = no hit (not normalised). Action ids are Habitat's (0 stop, 1 forward, 2 left, 3 right);
looks have none in InternNav and are refused. A task per episode (its instruction, ``finish_status``
"success": the episodes are the reference paths).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..depth import decode_mm
from ..description import INFO, DatasetDescription
from ..errors import InputError
from ..images import decode_image
from ..progress import progress_bar
from .lerobot import column_values, frame_pixels
from .rows import (TrainedOn, check_fps, count_rows, episodes, frame_yaw, primitive_taken, require_columns,
                   scene_name, table_files)

CODEBASE_VERSION = "v2.1"
FPS = 1
CHUNKS_SIZE = 1000  # episodes per chunk folder (LeRobot v2.1)
COLUMNS = ("rgb", "depth_mm", "position", "rotation", "action", "sample_id")
ACTIONS = (0, 1, 2, 3)  # Habitat's stop, forward, left, right: InternNav's discrete actions
DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.npy"
RGB_KEY, DEPTH_KEY = "observation.images.rgb", "observation.images.depth"
_VECTORS = {"observation.camera_position": 3, "observation.camera_orientation": 4,
            "observation.robot_position": 3, "observation.robot_orientation": 4}
SCHEMA = pa.schema([
    *[(name, pa.list_(pa.float64(), n)) for name, n in _VECTORS.items()],
    ("observation.camera_yaw", pa.float64()), ("observation.robot_yaw", pa.float64()),
    ("observation.progress", pa.float64()), ("observation.step", pa.int64()), ("observation.action", pa.int64()),
    ("timestamp", pa.float32()), ("frame_index", pa.int64()), ("episode_index", pa.int64()),
    ("index", pa.int64()), ("task_index", pa.int64()),
])
DEPTH_SETTING = "depth: {raw_mm: true}"
TRAINED_ON = TrainedOn("InternNav", 640, 480, 79.0, True, "InternNav 1a4287c scripts/eval/configs/vln_r2r.yaml",
                       "recipes/internnav.yaml")
_DTYPES = {pa.float64(): "float64", pa.float32(): "float32", pa.int64(): "int64"}


def export(dataset_dir: Path, description: DatasetDescription, out_dir: Path, progress: bool,
           fps: int = FPS) -> str:
    check_fps(fps)
    source = Path(dataset_dir) / INFO
    if "frames" not in description.tables:
        raise InputError(source, "tables.frames", f"dataset {description.name!r} has no frame per primitive "
                                                  "action, which InternNav trains on; rebuild it with "
                                                  f"`output: {{frames_table: true}}` and `{DEPTH_SETTING}`")
    if "depth_mm" not in description.tables["frames"].features:
        raise InputError(source, "tables.frames.features.depth_mm", "missing: InternNav reads a depth image "
                                                                    f"per frame; rebuild with `{DEPTH_SETTING}`")
    require_columns(dataset_dir, description, "frames", COLUMNS, "internnav")
    camera = description.recipe["camera"]
    shape = (camera["height"], camera["width"], 3)
    files = table_files(dataset_dir, description, "frames")
    scenes: dict[tuple[str, str], _SceneWriter] = {}
    frames = 0
    with progress_bar("export internnav", "row", count_rows(files), progress) as bar:
        for episode in episodes(dataset_dir, description, "frames", COLUMNS, "frame_index", bar):
            split, scene = episode.key[0], scene_name(episode.rows[0]["scene_id"])
            if (split, scene) not in scenes:
                scenes[(split, scene)] = _SceneWriter(out_dir / split / description.name / scene, fps, shape)
            scenes[(split, scene)].add(episode, camera)
            frames += len(episode.rows)
    for writer in scenes.values():
        writer.close()
    count = sum(len(w.episodes) for w in scenes.values())
    return f"InternNav (LeRobot v2.1 per scene): {count} episodes in {len(scenes)} scene folder(s), {frames} frames"


def _columns(episode, camera: dict) -> dict:
    """The episode's InternNav columns, one value per frame."""
    rows, last = episode.rows, len(episode.rows) - 1
    height, pitch = camera["sensor_height_m"], math.radians(camera["pitch_deg"])
    pitch_q = np.array([math.sin(pitch / 2), 0.0, 0.0, math.cos(pitch / 2)])  # about +X: positive looks up
    columns = {name: [] for name in SCHEMA.names if name.startswith("observation.")}
    for f, row in enumerate(rows):
        yaw, action = frame_yaw(episode, f), primitive_taken(episode, f)
        if action not in ACTIONS:
            raise InputError(episode.file, f"{row['sample_id']}.action", f"InternNav has no action {action} "
                                                                         "(its actions: 0 stop, 1 forward, "
                                                                         "2 left, 3 right)")
        x, y, z = row["position"]
        values = {
            "observation.camera_position": [x, y + height, z],
            "observation.camera_orientation": _multiply(row["rotation"], pitch_q).tolist(),
            "observation.robot_position": [x, y, z], "observation.robot_orientation": list(row["rotation"]),
            "observation.camera_yaw": yaw, "observation.robot_yaw": yaw,
            "observation.progress": f / last if last else 1.0, "observation.step": f,
            "observation.action": action,
        }
        for name, value in values.items():
            columns[name].append(value)
    return columns


def _multiply(a, b) -> np.ndarray:
    """The Hamilton product a * b of quaternions [x, y, z, w]: rotation b, then a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


class _SceneWriter:
    """One scene folder: its episodes' parquet and npy files as they come, meta/ at ``close``."""

    def __init__(self, folder: Path, fps: int, shape: tuple):
        self.folder, self.fps, self.shape = folder, fps, shape
        self.episodes: list[dict] = []
        self.tasks: list[dict] = []
        self.stats: list[dict] = []
        self.frames = 0

    def add(self, episode, camera: dict) -> None:
        index, task = len(self.episodes), len(self.tasks)
        chunk = index // CHUNKS_SIZE
        columns = _columns(episode, camera)
        n = len(episode.rows)
        columns.update({"timestamp": [f / self.fps for f in range(n)], "frame_index": list(range(n)),
                        "episode_index": [index] * n, "index": list(range(self.frames, self.frames + n)),
                        "task_index": [task] * n})
        table = pa.table(columns, schema=SCHEMA)
        path = self.folder / DATA_PATH.format(episode_chunk=chunk, episode_index=index)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        rgb = np.stack([frame_pixels(row["rgb"]["bytes"], self.shape, episode.file, row["sample_id"])
                        for row in episode.rows])
        depth = np.stack([self._depth(row, episode.file) for row in episode.rows])
        for key, array in ((RGB_KEY, rgb), (DEPTH_KEY, depth)):
            video = self.folder / VIDEO_PATH.format(episode_chunk=chunk, video_key=key, episode_index=index)
            video.parent.mkdir(parents=True, exist_ok=True)
            np.save(video, array)
        first = episode.rows[0]
        self.tasks.append({"task_index": task, "task": first["instruction"], "instruction_text": first["instruction"],
                           "finish_status": "success", "fail_reason": "", "episode_id": first["episode_id"],
                           "trajectory_id": first["trajectory_id"], "scene_id": first["scene_id"]})
        self.episodes.append({"episode_index": index, "tasks": [first["instruction"]], "length": n,
                              "episode_id": first["episode_id"]})
        self.stats.append({"episode_index": index, "task_index": {"min": task, "max": task},
                           "stats": _stats(table)})
        self.frames += n

    def _depth(self, row: dict, file: Path) -> np.ndarray:
        mm = decode_image(row["depth_mm"]["bytes"])
        if mm.shape != self.shape[:2] or mm.dtype != np.uint16:
            raise InputError(file, f"{row['sample_id']}.depth_mm", f"not a {self.shape[:2]} 16-bit depth image")
        return decode_mm(mm)

    def close(self) -> None:
        meta = self.folder / "meta"
        meta.mkdir(parents=True, exist_ok=True)
        for name, records in (("tasks.jsonl", self.tasks), ("episodes.jsonl", self.episodes),
                              ("episodes_stats.jsonl", self.stats)):
            (meta / name).write_text("".join(json.dumps(r, ensure_ascii=False) + "\n" for r in records))
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": None, "total_episodes": len(self.episodes),
                "total_frames": self.frames, "total_tasks": len(self.tasks), "total_videos": 0,
                "total_chunks": (len(self.episodes) - 1) // CHUNKS_SIZE + 1, "chunks_size": CHUNKS_SIZE,
                "fps": self.fps, "splits": {"train": f"0:{len(self.episodes)}"}, "data_path": DATA_PATH,
                "video_path": VIDEO_PATH, "features": _features(self.shape)}
        (meta / "info.json").write_text(json.dumps(info, indent=4) + "\n")


def _features(shape: tuple) -> dict:
    features = {RGB_KEY: {"dtype": "uint8", "shape": list(shape), "names": ["height", "width", "channels"]},
                DEPTH_KEY: {"dtype": "float32", "shape": list(shape[:2]), "names": ["height", "width"]}}
    for field in SCHEMA:
        vector = pa.types.is_fixed_size_list(field.type)
        dtype = field.type.value_type if vector else field.type
        features[field.name] = {"dtype": _DTYPES[dtype], "shape": [field.type.list_size if vector else 1],
                                "names": None}
    return features


def _stats(table: pa.Table) -> dict:
    """Per-episode stats of the numeric columns (LeRobot v2.1 episodes_stats.jsonl): min, max, mean, std,
    count."""
    stats = {}
    for name in table.column_names:
        values = column_values(table, name)
        stats[name] = {"min": values.min(0).tolist(), "max": values.max(0).tolist(),
                       "mean": values.mean(0).tolist(), "std": values.std(0).tolist(), "count": [len(table)]}
    return stats
