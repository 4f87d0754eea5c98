"""Export to NaVILA's VLN-CE training data: one record per steps row, read by ``LazyVLNCEDataset``.

Follows AnjieCheng/NaVILA at 76b98f233dd0fff05dfcd69435eec6740febff9d:
- llava/data/dataset.py, ``LazyVLNCEDataset``: ``data_path`` is a JSON list (or JSON lines) of records; a record
  with ``frames`` and ``video_id`` is a VLN-CE sample: ``frames`` are paths relative to ``image_folder``, the
  history first and the current observation last (llava/mm_utils.py ``vlnce_frame_sampling`` keeps the last
  one and samples the rest uniformly), ``q`` the instruction (the reader cleans and capitalises it and builds
  its own question around it), ``a`` the answer; ``conversations`` and the key ``image`` give the lengths its
  length-grouped sampler reads (``lengths`` adds 128 image tokens and ``modality_lengths`` counts a record as
  multimodal only when ``"image" in sample``).
- evaluation/vlnce_baselines/navila_trainer.py: answers are parsed with ``\\bis move forward\\b``,
  ``move forward (\\d+) cm``, ``turn left (\\d+) degree``, ``\\bstop\\b``, hence "The next action is move
  forward 75 cm." (the merged action: the reader's README data merges up to 3 primitives, as max_merge 3).
  Its agent keeps a frame after every primitive action (25 cm / 15 degrees) as its history.

Layout, per split (each one a NaVILA dataset: ``data_path`` <split>/annotations.json, ``image_path`` <split>):

    <split>/annotations.json         [{video_id, frames, image, q, a, conversations, sample_id}, ...]
    <split>/<episode_id>/frame_<f>.jpg    the frame's rgb, its stored bytes (.png/.webp when so encoded)

One record per row of the steps table (per sample of the balance index where the recipe rebalances: a row
as many times as it lists it, with ``copy`` 0, 1, ...; the copies share the frame files). Where the build has the frames table, ``frames`` are the frames after
every primitive action up to the row's pose (``frame_<f>``, f its frame index), as NaVILA's agent sees them;
otherwise the merged steps' frames up to the row (``frame_<t>``, t its step). ``image`` is the current frame.
"""
from __future__ import annotations

from pathlib import Path

from ..description import DatasetDescription
from ..errors import InputError
from ..progress import progress_bar
from .rows import (JsonLists, TrainedOn, count_rows, episodes, image_suffix, require_columns, sample_copies,
                   step_order, table_files)

COLUMNS = ("rgb", "actions", "sample_id")
FRAME_COLUMNS = ("rgb", "step", "sample_id")
# NaVILA's evaluation/habitat_extensions/config/vlnce_task.yaml (RGB_SENSOR; as in its forks' copies)
TRAINED_ON = TrainedOn("NaVILA", 512, 512, 90.0, True, "NaVILA evaluation/habitat_extensions/config/vlnce_task.yaml",
                       "recipes/navila.yaml")
# NaVILA's action words; the recipe's own wording may differ, and NaVILA's parser reads only these
WORDS = {"forward": "move forward {amount} cm", "left": "turn left {amount} degrees",
         "right": "turn right {amount} degrees", "stop": "stop"}


def export(dataset_dir: Path, description: DatasetDescription, out_dir: Path, progress: bool) -> str:
    require_columns(dataset_dir, description, "steps", COLUMNS, "navila")
    if "frames" in description.tables:
        return _export_primitive(dataset_dir, description, out_dir, progress)
    files = table_files(dataset_dir, description, "steps")
    order = step_order(description)
    copies = sample_copies(dataset_dir, description)
    with progress_bar("export navila", "row", count_rows(files), progress) as bar, \
            JsonLists(out_dir, "annotations.json") as records:
        for episode in episodes(dataset_dir, description, "steps", COLUMNS, order, bar):
            split, episode_id = episode.key
            frames = []
            for row in episode.rows:
                frames.append(_write_frame(out_dir, episode, row, row[order]))
                _add(records, split, _record(episode_id, list(frames), row, episode.file), copies)
    return _summary(records, copies)


def _export_primitive(dataset_dir: Path, description: DatasetDescription, out_dir: Path, progress: bool) -> str:
    """Records whose history is every frame of table frames up to the row's pose."""
    require_columns(dataset_dir, description, "frames", FRAME_COLUMNS, "navila")
    frame_files, steps_files = (table_files(dataset_dir, description, t) for t in ("frames", "steps"))
    order = step_order(description)
    copies = sample_copies(dataset_dir, description)
    with progress_bar("export navila", "row", count_rows(frame_files) + count_rows(steps_files), progress) as bar, \
            JsonLists(out_dir, "annotations.json") as records:
        names, starts = {}, {}  # per episode: its frames' file names; the first frame of each merged step
        for episode in episodes(dataset_dir, description, "frames", FRAME_COLUMNS, "frame_index", bar):
            names[episode.key] = [_write_frame(out_dir, episode, row, row["frame_index"]) for row in episode.rows]
            starts[episode.key] = {}
            for row in episode.rows:
                starts[episode.key].setdefault(row["step"], row["frame_index"])
        columns = COLUMNS[1:] + (("frame_index",) if order == "frame_index" else ())
        for episode in episodes(dataset_dir, description, "steps", columns, order, bar):
            if episode.key not in names:
                raise InputError(episode.file, "episode_id", f"episode {episode.name}: not in table frames")
            for row in episode.rows:
                frame = row[order] if order == "frame_index" else _step_start(starts[episode.key], row, episode)
                _add(records, episode.key[0], _record(episode.key[1], names[episode.key][:frame + 1], row,
                                                      episode.file), copies)
    return _summary(records, copies)


def _add(records: JsonLists, split: str, record: dict, copies) -> None:
    """Add ``record``, as many times as the balance index lists its row (``copy`` 0, 1, ...), once without one."""
    if copies is None:
        records.add(split, record)
        return
    for copy in range(copies[record["sample_id"]]):
        records.add(split, {**record, "copy": copy})


def _summary(records: JsonLists, copies) -> str:
    return records.summary("NaVILA samples") + (" (balanced: meta/balance.parquet)" if copies is not None else "")


def _step_start(starts: dict, row: dict, episode) -> int:
    """The frame at which merged step ``row['step']`` starts (the final stop's: the episode's last frame)."""
    if row["step"] not in starts:
        raise InputError(episode.file, "step", f"episode {episode.name}: step {row['step']} has no frame in "
                                               "table frames")
    return starts[row["step"]]


def _write_frame(out_dir: Path, episode, row: dict, index: int) -> str:
    """Write ``row``'s rgb as ``<split>/<episode_id>/frame_<index>``; its path relative to the split folder."""
    split, episode_id = episode.key
    folder = out_dir / split / episode_id
    folder.mkdir(parents=True, exist_ok=True)
    data = row["rgb"]["bytes"]
    name = f"frame_{index}" + image_suffix(data, episode.file, row["sample_id"] + ".rgb")
    (folder / name).write_bytes(data)
    return f"{episode_id}/{name}"


def _record(episode_id: str, frames: list[str], row: dict, file: Path) -> dict:
    question, answer = row["instruction"], f"The next action is {answer_words(row['actions'][0], file, row)}."
    return {"video_id": episode_id, "frames": frames, "image": frames[-1], "q": question, "a": answer,
            "conversations": [{"from": "human", "value": question}, {"from": "gpt", "value": answer}],
            "sample_id": row["sample_id"]}


def answer_words(label: dict, file: Path, row: dict) -> str:
    """A merged action label ``{kind, amount, unit, text}`` in NaVILA's words ("move forward 75 cm");
    InputError for an action NaVILA has no words for (the looks of RxR-CE)."""
    if label["kind"] not in WORDS:
        raise InputError(file, f"{row['sample_id']}.actions", f"NaVILA has no action {label['kind']!r} "
                                                              "(its actions: forward, left, right, stop)")
    return WORDS[label["kind"]].format(amount=f"{label['amount']:g}" if label["amount"] is not None else "")
