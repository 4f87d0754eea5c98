"""Export to StreamVLN's trajectory data: a frame per primitive action, read by ``VLNActionDataset``.

Follows InternRobotics/StreamVLN at e48f6ff7e9201d93aae003e8f64b04c00cec13bc:
- streamvln/dataset/vln_action_dataset.py, ``VLNActionDataset``: each folder of ``video_folder`` holds
  annotations.json, a list of ``{id, video, instructions, actions}``; ``video`` is relative to the folder;
  the frames are ``sorted(os.listdir(<video>/rgb))``; ``actions[1:] + [0]`` are the actions taken at frames
  0, 1, ... (``actions[0]`` is -1, the final stop implied), so there is one frame per entry of ``actions``;
  episodes with fewer than 4 entries are skipped.
- streamvln/streamvln_trajectory_generation.py, which writes that data: ``video`` is
  ``images/<scene>_<dataset>_<episode_id:06d>`` (scene = ``scene_id.split("/")[-2]``; a closed-loop rollout's,
  episode id ``<id>-d<round>``, adds ``_d<round>``, a recovery rollout's, ``<id>-r<index>``, ``_r<index>``;
  streamvln_dagger.py keeps the id), frames
  ``rgb/001.jpg``, ``002.jpg``, ... (1-based, the start pose first), ``actions`` ``[-1, a1, a2, ...]`` with
  ``a_i`` the primitive action (1 forward, 2 left, 3 right) that led to frame i, ``instructions`` a list.

Layout, per split (each one a StreamVLN ``video_folder``):

    <split>/annotations.json
    <split>/images/<scene>_<name>_<episode_id:06d>/rgb/001.jpg ...   (``name``: the dataset's name)

Frame files hold the stored bytes (.png/.webp when the build encodes so; the reader opens any); numbers have
at least 3 digits and as many as the episode's frame count needs, so that their sorted order is their order.
The frames come from the build's ``frames`` table (one row per primitive action, frame_index 0 the start
pose); a build without it is refused: merged-step frames are a sparser video than StreamVLN trains on.
"""
from __future__ import annotations

import re
from pathlib import Path

from ..description import INFO, DatasetDescription
from ..errors import InputError
from ..progress import progress_bar
from .rows import (JsonLists, TrainedOn, count_rows, episodes, image_suffix, require_columns, scene_name,
                   table_files)

COLUMNS = ("rgb", "action", "sample_id")
PRIMITIVES = {1, 2, 3}  # FORWARD, LEFT, RIGHT: what can lead to a frame (the stop is implied, no frame)
FRAMES_SETTING = "output: {frames_table: true}"
TRAINED_ON = TrainedOn("StreamVLN", 640, 480, 79.0, True, "StreamVLN 0796d50 config/vln_r2r.yaml",
                       "recipes/streamvln.yaml")


def export(dataset_dir: Path, description: DatasetDescription, out_dir: Path, progress: bool) -> str:
    if "frames" not in description.tables:
        raise InputError(Path(dataset_dir) / INFO, "tables.frames",
                         f"dataset {description.name!r} has no frame per primitive action, which StreamVLN "
                         f"trains on; rebuild it with `{FRAMES_SETTING}` in the recipe")
    require_columns(dataset_dir, description, "frames", COLUMNS, "streamvln")
    files = table_files(dataset_dir, description, "frames")
    frames = 0
    with progress_bar("export streamvln", "row", count_rows(files), progress) as bar, \
            JsonLists(out_dir, "annotations.json") as annotations:
        for episode in episodes(dataset_dir, description, "frames", COLUMNS, "frame_index", bar):
            split = episode.key[0]
            record = _record(episode, description.name)
            rgb = out_dir / split / record["video"] / "rgb"
            if rgb.exists():
                raise InputError(episode.file, "episode_id", f"episode {episode.name}: a second episode of "
                                                             f"video {record['video']} in split {split}")
            rgb.mkdir(parents=True)
            width = max(3, len(str(len(episode.rows))))
            for row in episode.rows:
                data = row["rgb"]["bytes"]
                suffix = image_suffix(data, episode.file, row["sample_id"] + ".rgb")
                (rgb / f"{row['frame_index'] + 1:0{width}d}{suffix}").write_bytes(data)
            annotations.add(split, record)
            frames += len(episode.rows)
    return f"{annotations.summary('StreamVLN episodes')}, {frames} frames"


def _record(episode, name: str) -> dict:
    first = episode.rows[0]
    # a closed-loop rollout (dataforge.dagger) is "<id>-d<round>", a recovery rollout (dataforge.recovery)
    # "<id>-r<index>": StreamVLN's DAgger data keeps the episode's id; its video gets the round or index, so
    # that it stands beside the episode's own
    match = re.fullmatch(r"(\d+)(?:-([dr]\d+))?", str(first["episode_id"]))
    if match is None:
        raise InputError(episode.file, "episode_id", f"episode {episode.name}: StreamVLN ids are integers, "
                                                     f"got {first['episode_id']!r}")
    episode_id, rollout_suffix = int(match[1]), "" if match[2] is None else f"_{match[2]}"
    actions = [row["action"] for row in episode.rows]
    if actions[0] != -1 or any(a not in PRIMITIVES for a in actions[1:]):
        raise InputError(episode.file, "action", f"episode {episode.name}: expected -1 at frame 0 and then "
                                                 f"forward/left/right (1-3), got {actions[:8]}...")
    return {"id": episode_id, "video": f"images/{scene_name(first['scene_id'])}_{name}_{episode_id:06d}{rollout_suffix}",
            "instructions": [first["instruction"]], "actions": actions}
