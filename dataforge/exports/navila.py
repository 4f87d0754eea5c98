"""Export to NaVILA's VLN-CE training data: one record per merged step, read by ``LazyVLNCEDataset``.

Follows AnjieCheng/NaVILA at 76b98f233dd0fff05dfcd69435eec6740febff9d:
- llava/data/dataset.py, ``LazyVLNCEDataset``: ``data_path`` is a JSON list (or JSON lines) of records; a record
  with ``frames`` and ``video_id`` is a VLN-CE sample: ``frames`` are paths relative to ``image_folder``, the
  history first and the current observation last (llava/mm_utils.py ``vlnce_frame_sampling`` keeps the last
  one and samples the rest uniformly), ``q`` the instruction (the reader cleans and capitalises it and builds
  its own question around it), ``a`` the answer; ``conversations`` gives the lengths its length-grouped
  sampler reads (``lengths``, ``modality_lengths``).
- evaluation/vlnce_baselines/navila_trainer.py: answers are parsed with ``\\bis move forward\\b``,
  ``move forward (\\d+) cm``, ``turn left (\\d+) degree``, ``\\bstop\\b``, hence "The next action is move
  forward 75 cm." (the merged action: the reader's README data merges up to 3 primitives, as max_merge 3).

Layout, per split (each one a NaVILA dataset: ``data_path`` <split>/annotations.json, ``image_path`` <split>):

    <split>/annotations.json                 [{video_id, frames, q, a, conversations, sample_id}, ...]
    <split>/<episode_id>/frame_<t>.jpg        row t's rgb, its stored bytes (.png/.webp when so encoded)

One record per row of the steps table with the frames of rows 0..t of its episode: the merged steps' frames,
or every frame's with ``step_rows: primitive`` (t is then ``frame_index``; NaVILA's evaluation also keeps
a frame after every primitive action).
"""
from __future__ import annotations

from pathlib import Path

from ..description import DatasetDescription
from ..errors import InputError
from ..progress import progress_bar
from .rows import (JsonLists, count_rows, episodes, image_suffix, require_columns, step_order,
                   table_files)

COLUMNS = ("rgb", "actions", "sample_id")
# NaVILA's action words; the recipe's own wording may differ, and NaVILA's parser reads only these
WORDS = {"forward": "move forward {amount} cm", "left": "turn left {amount} degrees",
         "right": "turn right {amount} degrees", "stop": "stop"}


def export(dataset_dir: Path, description: DatasetDescription, out_dir: Path, progress: bool) -> str:
    require_columns(dataset_dir, description, "steps", COLUMNS, "navila")
    files = table_files(dataset_dir, description, "steps")
    order = step_order(description)
    with progress_bar("export navila", "row", count_rows(files), progress) as bar, \
            JsonLists(out_dir, "annotations.json") as records:
        for episode in episodes(dataset_dir, description, "steps", COLUMNS, order, bar):
            split, episode_id = episode.key
            folder = out_dir / split / episode_id
            folder.mkdir(parents=True, exist_ok=True)
            frames = []
            for row in episode.rows:
                data = row["rgb"]["bytes"]
                name = f"frame_{row[order]}" + image_suffix(data, episode.file, row["sample_id"] + ".rgb")
                (folder / name).write_bytes(data)
                frames.append(f"{episode_id}/{name}")
                records.add(split, _record(episode_id, list(frames), row, episode.file))
    return records.summary("NaVILA samples")


def _record(episode_id: str, frames: list[str], row: dict, file: Path) -> dict:
    question, answer = row["instruction"], f"The next action is {answer_words(row['actions'][0], file, row)}."
    return {"video_id": episode_id, "frames": frames, "q": question, "a": answer,
            "conversations": [{"from": "human", "value": question}, {"from": "gpt", "value": answer}],
            "sample_id": row["sample_id"]}


def answer_words(label: dict, file: Path, row: dict) -> str:
    """A merged action label ``{kind, amount, unit, text}`` in NaVILA's words ("move forward 75 cm");
    InputError for an action NaVILA has no words for (the looks of RxR-CE)."""
    if label["kind"] not in WORDS:
        raise InputError(file, f"{row['sample_id']}.actions", f"NaVILA has no action {label['kind']!r} "
                                                              "(its actions: forward, left, right, stop)")
    return WORDS[label["kind"]].format(amount=f"{label['amount']:g}" if label["amount"] is not None else "")
