"""``validate(dir)``: check a built dataset against its manifest.

Checks, per shard: the files exist with the recorded size and sha256, row counts, the schema equals the
declared features, every image decodes, and every episode is complete (steps 0..num_steps-1 exactly once and
one reasoning row). Also the dataset content hash and files that the manifest does not list.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from tqdm import tqdm

from .shards import file_sha256

IMAGE_COLUMNS_STEPS = ("rgb", "history", "pano_rgb", "pano_depth", "next_pano_rgb", "next_pano_depth",
                       "pano_depth_mm", "next_pano_depth_mm")
IMAGE_COLUMNS_REASONING = ("frames",)


def _load_json(path: Path, problems: list[str]):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        problems.append(f"{path}: missing")
    except json.JSONDecodeError as err:
        problems.append(f"{path}: not valid JSON ({err})")
    return None


def _decode_all(table, columns, where: str, problems: list[str], decode_images: bool) -> None:
    import cv2

    for column in columns:
        if column not in table.column_names:
            continue
        for i, value in enumerate(table.column(column).to_pylist()):
            items = value if isinstance(value, list) else [value]
            for item in items:
                if not item or not item.get("bytes"):
                    problems.append(f"{where}: row {i}: {column}: empty image")
                    continue
                if decode_images and cv2.imdecode(np.frombuffer(item["bytes"], np.uint8),
                                                  cv2.IMREAD_UNCHANGED) is None:
                    problems.append(f"{where}: row {i}: {column}: image does not decode")


def _check_file(out_dir: Path, record: dict, expected_schema_names: list[str], image_columns, problems,
                decode_images: bool):
    path = out_dir / record["path"]
    if not path.exists():
        problems.append(f"{record['path']}: missing")
        return None
    if path.stat().st_size != record["bytes"]:
        problems.append(f"{record['path']}: {path.stat().st_size} bytes, manifest says {record['bytes']}")
    if file_sha256(path) != record["sha256"]:
        problems.append(f"{record['path']}: sha256 differs from the manifest")
    try:
        table = pq.read_table(path)
    except Exception as err:  # noqa: BLE001 - any unreadable file is a finding, not a crash
        problems.append(f"{record['path']}: unreadable Parquet ({err})")
        return None
    if table.num_rows != record["rows"]:
        problems.append(f"{record['path']}: {table.num_rows} rows, manifest says {record['rows']}")
    if table.column_names != expected_schema_names:
        problems.append(f"{record['path']}: columns {table.column_names} differ from meta/info.json")
    _decode_all(table, image_columns, record["path"], problems, decode_images)
    return table


def _check_episodes(shard: dict, steps, reasoning, with_reasoning: bool, problems: list[str]) -> None:
    if steps is None:
        return
    seen: dict[str, list[int]] = {}
    num_steps: dict[str, int] = {}
    for episode_id, step, n in zip(steps.column("episode_id").to_pylist(), steps.column("step").to_pylist(),
                                   steps.column("num_steps").to_pylist()):
        seen.setdefault(episode_id, []).append(step)
        num_steps[episode_id] = n
    for episode_id in shard["episodes"]:
        got = sorted(seen.get(episode_id, []))
        if got != list(range(num_steps.get(episode_id, 0))) or not got:
            problems.append(f"{shard['name']}: episode {episode_id}: steps {got[:5]}... incomplete")
    extra = set(seen) - set(shard["episodes"])
    if extra:
        problems.append(f"{shard['name']}: rows of episodes not in the manifest: {sorted(extra)[:5]}")
    if with_reasoning and reasoning is not None:
        reasoning_ids = reasoning.column("episode_id").to_pylist()
        if sorted(reasoning_ids) != sorted(shard["episodes"]):
            problems.append(f"{shard['name']}: reasoning rows do not match the shard's episodes")


def validate(out_dir: str | Path, decode_images: bool = True, progress: bool = True) -> list[str]:
    """Every problem found in the dataset at ``out_dir``, one line each; empty for a sound dataset."""
    from .builder import dataset_hash

    out_dir = Path(out_dir)
    problems: list[str] = []
    manifest = _load_json(out_dir / "meta" / "manifest.json", problems)
    info = _load_json(out_dir / "meta" / "info.json", problems)
    if manifest is None or info is None:
        return problems
    step_columns = list(info["tables"]["steps"]["features"])
    reasoning_columns = list(info["tables"]["reasoning"]["features"])
    with_reasoning = "instruction_reasoning" in info["tasks"]
    listed = set()
    for shard in tqdm(manifest["shards"], desc="validate", unit="shard", disable=not progress):
        files = shard["files"]
        listed.update(f["path"] for f in files.values())
        steps = _check_file(out_dir, files["steps"], step_columns, IMAGE_COLUMNS_STEPS, problems, decode_images)
        reasoning = _check_file(out_dir, files["reasoning"], reasoning_columns, IMAGE_COLUMNS_REASONING,
                                problems, decode_images)
        _check_episodes(shard, steps, reasoning, with_reasoning, problems)
    if dataset_hash(manifest["shards"]) != manifest["content_hash"]:
        problems.append("meta/manifest.json: content_hash does not match the shard hashes")
    if manifest["content_hash"] != info["content_hash"]:
        problems.append("meta/info.json: content_hash differs from meta/manifest.json")
    for path in sorted((out_dir / "data").rglob("*")):
        relative = str(path.relative_to(out_dir))
        if path.is_file() and relative not in listed:
            problems.append(f"{relative}: not listed in the manifest (left by an interrupted build?)")
    return problems
