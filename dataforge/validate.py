"""``validate(dir)``: check a built dataset against its manifest.

Checks, per shard: the files exist with the recorded size and sha256, row counts, the columns (names and
types) are the features in meta/info.json, every image decodes, every panorama column has one image per
face, and every episode is complete (steps 0..num_steps-1 exactly once and one reasoning row). Also the counts
and the content hash of the dataset, the balance index (``rebalance``) against the steps and its counts,
files under data/ that the manifest does not list (such as a killed
build's hidden temporary files) and temporary files anywhere else (``meta/.info.json.*.tmp``).
Every problem is one line that starts with the file (relative to the dataset folder) it is about.
"""
from __future__ import annotations

import fnmatch
import json
from collections import Counter
from pathlib import Path, PurePosixPath

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from .description import INFO, DatasetDescription, TableInfo
from .errors import InputError
from .output_folder import MANIFEST_FILE
from .shards import TEMP_PATTERN, dataset_hash
from .storage import open_storage

MANIFEST = MANIFEST_FILE


def validate(out_dir: str | Path, decode_images: bool = True, progress: bool = True,
             storage_options: dict | None = None) -> list[str]:
    """Every problem found in the dataset at ``out_dir`` (a folder, or an object store URI such as
    ``s3://bucket/prefix`` with ``storage_options`` as in a recipe), one line each; empty for a sound dataset.
    InputError when ``out_dir`` is not a folder."""
    storage = open_storage(out_dir, storage_options)
    if not storage.is_folder():
        raise InputError(storage, "", "no such folder")
    problems: list[str] = []
    manifest = _load_json(storage, MANIFEST, problems)
    info = _load_json(storage, INFO, problems)
    if manifest is None or info is None:
        return problems
    try:
        description = DatasetDescription.from_dict(info, INFO)
    except InputError as err:
        return [err.one_line()]
    try:
        shards = list(manifest["shards"])
    except (KeyError, TypeError) as err:
        return [f"{MANIFEST}: malformed, no {err}"]
    listed: set[str] = set()
    for i, shard in enumerate(tqdm(shards, desc="validate", unit="shard", disable=None if progress else True)):
        try:
            listed.update(f["path"] for f in shard["files"].values())
            _check_shard(storage, shard, description, decode_images, problems)
        except (KeyError, TypeError, AttributeError) as err:
            problems.append(f"{MANIFEST}: shards[{i}]: malformed record, no {err}")
    _check_totals(manifest, description, shards, problems)
    if description.balance is not None:
        _check_balance(storage, description.balance, shards, problems)
    for relative in storage.list_files("data"):
        if relative not in listed:
            problems.append(f"{relative}: not listed in the manifest (left by an interrupted build?)")
    for relative in storage.list_files():  # those under data/ are reported above
        if not relative.startswith("data/") and fnmatch.fnmatchcase(PurePosixPath(relative).name, TEMP_PATTERN):
            problems.append(f"{relative}: a temporary file left by an interrupted build (a rerun of the build "
                            "removes it)")
    return problems


def _load_json(storage, relative: str, problems: list[str]):
    if not storage.inside(relative):
        problems.append(f"{relative}: leads outside the dataset folder (a symlink); not read")
        return None
    try:
        return json.loads(storage.read_text(relative))
    except FileNotFoundError:
        problems.append(f"{relative}: missing")
    except (OSError, ValueError, RecursionError) as err:
        problems.append(f"{relative}: not valid JSON ({err})")
    return None


def _check_shard(storage, shard: dict, description: DatasetDescription, decode_images: bool,
                 problems: list[str]) -> None:
    files = shard["files"]
    tables = {}
    for name, record in files.items():
        if name not in description.tables:
            problems.append(f"{record['path']}: of a table {name!r} that {INFO} does not describe")
            continue
        tables[name] = _check_file(storage, record, description.tables[name], problems, decode_images)
    steps, reasoning = tables.get("steps"), tables.get("reasoning")
    if steps is not None:
        for column in description.panorama.columns:
            _check_image_counts(steps, column, len(description.panorama.faces), files["steps"]["path"], problems)
        _check_episodes(files["steps"]["path"], shard["episodes"], steps, problems)
    for name in description.tables:
        if name not in files:
            problems.append(f"{MANIFEST}: shard {shard['name']} has no file of table {name!r}")
    if tables.get("frames") is not None:
        _check_frames(files["frames"]["path"], shard["episodes"], tables["frames"], problems)
    with_reasoning = any(task.table == "reasoning" for task in description.tasks.values())
    if with_reasoning and reasoning is not None and \
            sorted(reasoning.column("episode_id").to_pylist()) != sorted(shard["episodes"]):
        problems.append(f"{files['reasoning']['path']}: reasoning rows do not match the shard's episodes")


def _check_balance(storage, balance, shards: list[dict], problems: list[str]) -> None:
    """The balance index lists only steps rows, as many of each class as meta/info.json says."""
    try:
        index = pq.read_table(storage.open_input(balance.file), columns=["sample_id", "label"])
    except (OSError, pa.ArrowInvalid) as err:
        problems.append(f"{balance.file}: unreadable ({str(err).splitlines()[0]})")
        return
    rows = {sample_id for shard in shards for sample_id in
            pq.read_table(storage.open_input(shard["files"]["steps"]["path"]), columns=["sample_id"]).column(0).to_pylist()}
    unknown = sorted(set(index.column("sample_id").to_pylist()) - rows)
    if unknown:
        problems.append(f"{balance.file}: samples of no steps row: {unknown[:3]}")
    counts = dict(sorted(Counter(index.column("label").to_pylist()).items()))
    if counts != dict(sorted(balance.counts_after.items())):
        problems.append(f"{balance.file}: {counts} samples per class, {INFO} balance.counts_after says "
                        f"{balance.counts_after}")


def _check_frames(name: str, episodes: list[str], frames, problems: list[str]) -> None:
    """Table frames holds the shard's episodes, sorted by episode id, each's frames numbered 0, 1, ... in
    order."""
    ids = frames.column("episode_id").to_pylist()
    indices = frames.column("frame_index").to_pylist()
    if sorted(set(ids)) != sorted(episodes):
        problems.append(f"{name}: frame rows do not match the shard's episodes")
    first: dict[str, int] = {}
    for i, episode in enumerate(ids):
        first.setdefault(episode, i)
    expected = [i - first[episode] for i, episode in enumerate(ids)]  # counting from each episode's first row
    if ids != sorted(ids) or indices != expected:
        problems.append(f"{name}: frames are not sorted by (episode_id, frame_index) from frame 0")


def _check_file(storage, record: dict, table_info: TableInfo, problems: list[str], decode_images: bool):
    """The table of one shard file after checking it against its record; None when it cannot be read."""
    name = record["path"]
    if not storage.inside(name):
        problems.append(f"{name}: outside the dataset folder (the manifest is untrusted); not read")
        return None
    if not storage.is_file(name):
        problems.append(f"{name}: missing")
        return None
    size = storage.size(name)
    if size != record["bytes"]:
        problems.append(f"{name}: {size} bytes, the manifest says {record['bytes']}")
    elif storage.sha256(name) != record["sha256"]:
        problems.append(f"{name}: sha256 differs from the manifest (the file changed after the build)")
    try:
        table = pq.read_table(storage.open_input(name))
    except Exception as err:  # noqa: BLE001 - any unreadable file is a finding, not a crash
        problems.append(f"{name}: unreadable Parquet ({' '.join(str(err).split())})")
        return None
    if table.num_rows != record["rows"]:
        problems.append(f"{name}: {table.num_rows} rows, the manifest says {record['rows']}")
    # meta/info.json lists the features in sorted order, so only names and types can be compared
    columns = {field.name: _arrow_type_name(field.type) for field in table.schema}
    declared = {column: feature.dtype for column, feature in table_info.features.items()}
    if columns != declared:
        problems.append(f"{name}: columns differ from {INFO}: {_differences(columns, declared)}")
    _check_images(table, table_info.image_columns, name, problems, decode_images)
    return table


def _arrow_type_name(arrow_type) -> str:
    """``str(arrow_type)`` as meta/info.json writes it: Parquet calls a list's items "element", Arrow "item"."""
    return str(arrow_type).replace("<element: ", "<item: ")


def _differences(columns: dict, declared: dict) -> str:
    parts = [f"{c} ({t}) not declared" for c, t in columns.items() if declared.get(c) != t] + \
            [f"{c} ({t}) missing" for c, t in declared.items() if columns.get(c) != t]
    return "; ".join(parts)


def _check_images(table, columns, where: str, problems: list[str], decode_images: bool) -> None:
    import cv2

    for column in columns:
        if column not in table.column_names:
            continue
        for i, value in enumerate(table.column(column).to_pylist()):
            for item in value if isinstance(value, list) else [value]:
                if not item or not item.get("bytes"):
                    problems.append(f"{where}: row {i}: {column}: empty image")
                elif decode_images and cv2.imdecode(np.frombuffer(item["bytes"], np.uint8),
                                                    cv2.IMREAD_UNCHANGED) is None:
                    problems.append(f"{where}: row {i}: {column}: image does not decode")


def _check_image_counts(table, column: str, faces: int, where: str, problems: list[str]) -> None:
    """Each row of a panorama ``column`` holds one image per face."""
    if column not in table.column_names:
        return
    for i, value in enumerate(table.column(column).to_pylist()):
        if len(value) != faces:
            problems.append(f"{where}: row {i}: {column}: {len(value)} images for {faces} panorama faces")


def _check_episodes(where: str, episodes: list[str], steps, problems: list[str]) -> None:
    """Each episode of the shard has rows for steps 0..num_steps-1, each once (with rows at every frame: each
    once among the rows at a merged step); no rows of other episodes."""
    seen: dict[str, list[int]] = {}
    num_steps: dict[str, int] = {}
    at_merged = steps.column("at_merged_step").to_pylist() if "at_merged_step" in steps.column_names \
        else [True] * steps.num_rows
    for episode_id, step, n, merged in zip(steps.column("episode_id").to_pylist(), steps.column("step").to_pylist(),
                                           steps.column("num_steps").to_pylist(), at_merged):
        seen.setdefault(episode_id, [])
        if merged:
            seen[episode_id].append(step)
        num_steps[episode_id] = n
    for episode_id in episodes:
        got = sorted(seen.get(episode_id, []))
        if not got:
            problems.append(f"{where}: episode {episode_id}: no rows")
            continue
        expected = list(range(num_steps[episode_id]))
        if got != expected:
            missing = sorted(set(expected) - set(got))
            repeated = sorted({s for s in got if got.count(s) > 1})
            problems.append(f"{where}: episode {episode_id}: {len(got)} rows for {len(expected)} steps"
                            + (f", missing steps {_some(missing)}" if missing else "")
                            + (f", repeated steps {_some(repeated)}" if repeated else ""))
    extra = set(seen) - set(episodes)
    if extra:
        problems.append(f"{where}: rows of episodes the manifest does not list: {_some(sorted(extra))}")


def _check_totals(manifest: dict, description: DatasetDescription, shards: list[dict], problems: list[str]) -> None:
    try:
        if dataset_hash(shards) != manifest["content_hash"]:
            problems.append(f"{MANIFEST}: content_hash does not match the shard hashes")
        counts = {"shards": len(shards), "episodes": sum(len(s["episodes"]) for s in shards),
                  "steps": sum(s["files"]["steps"]["rows"] for s in shards),
                  "reasoning": sum(s["files"]["reasoning"]["rows"] for s in shards)}
    except (KeyError, TypeError, AttributeError) as err:
        problems.append(f"{MANIFEST}: malformed, no {err}")
        return
    if manifest.get("counts") != counts:
        problems.append(f"{MANIFEST}: counts {manifest.get('counts')} differ from the shards' {counts}")
    if description.content_hash != manifest["content_hash"]:
        problems.append(f"{INFO}: content_hash differs from {MANIFEST}")
    if description.counts.to_dict() != manifest.get("counts"):
        problems.append(f"{INFO}: counts differ from {MANIFEST}")


def _some(items: list, limit: int = 5) -> str:
    """The first ``limit`` items, with an ellipsis when there are more."""
    return ", ".join(map(str, items[:limit])) + (", ..." if len(items) > limit else "")
