"""What a built dataset holds: counts, bytes per column (from the Parquet footers), rows per split and scene,
and the recipe it was built from.

    report = inspect_dataset("build/demo")      # JSON-ready dict
    print(format_report(report))                # what ``dataforge inspect`` prints
"""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq
import yaml

from .dataset_check import checked_dataset, reading_rows
from .description import load_meta, made_with
from .storage import open_storage


def shard_files(dataset_dir, table: str = "steps", storage_options: dict | None = None) -> list:
    """The Parquet files of ``table`` in shard order, as listed in meta/manifest.json: paths in a local
    folder, open pyarrow files in an object store."""
    storage = open_storage(dataset_dir, storage_options)
    manifest = load_meta(storage, "manifest")
    return [storage.open_input(record["files"][table]["path"])
            for record in sorted(manifest["shards"], key=lambda r: r["index"])]


def column_bytes(files: list) -> dict[str, dict[str, int]]:
    """Per top-level column, summed over the files' row groups: ``{"bytes": on disk (compressed),
    "uncompressed": before compression}``, from the Parquet footers alone."""
    sizes: dict[str, dict[str, int]] = {}
    for path in files:
        metadata = pq.ParquetFile(path).metadata
        for g in range(metadata.num_row_groups):
            group = metadata.row_group(g)
            for c in range(group.num_columns):
                chunk = group.column(c)
                entry = sizes.setdefault(chunk.path_in_schema.split(".")[0], {"bytes": 0, "uncompressed": 0})
                entry["bytes"] += chunk.total_compressed_size
                entry["uncompressed"] += chunk.total_uncompressed_size
    return sizes


def _size(file) -> int:
    """Bytes of a shard file: a path, or an open pyarrow file."""
    return file.stat().st_size if isinstance(file, Path) else file.size()


def _table_report(files: list) -> dict:
    rows = sum(pq.ParquetFile(p).metadata.num_rows for p in files)
    columns = column_bytes(files)
    column_total = sum(c["bytes"] for c in columns.values()) or 1
    return {
        "files": len(files), "rows": rows, "bytes": sum(_size(p) for p in files),
        "columns": {name: {**c, "share": c["bytes"] / column_total, "bytes_per_row": c["bytes"] / rows if rows else 0}
                    for name, c in sorted(columns.items(), key=lambda kv: -kv[1]["bytes"])},
    }


def _breakdown(files: list) -> tuple[dict, dict]:
    """Episodes and step rows per split and per scene."""
    steps = {"split": Counter(), "scene_id": Counter()}
    episodes = set()  # distinct (split, scene_id, episode_id)
    for path in files:
        with reading_rows(path):
            table = pq.read_table(path, columns=["split", "scene_id", "episode_id"]).to_pydict()
        steps["split"].update(table["split"])
        steps["scene_id"].update(table["scene_id"])
        episodes.update(zip(table["split"], table["scene_id"], table["episode_id"]))
    episode_counts = {"split": Counter(e[0] for e in episodes), "scene_id": Counter(e[1] for e in episodes)}
    per = {key: {value: {"episodes": episode_counts[key][value], "steps": count}
                 for value, count in sorted(steps[key].items())} for key in steps}
    return per["split"], per["scene_id"]


def inspect_dataset(dataset_dir, storage_options: dict | None = None) -> dict:
    """A JSON-ready description of the dataset in ``dataset_dir`` (a folder or an object store URI; see
    ``format_report`` for the fields)."""
    storage = open_storage(dataset_dir, storage_options)
    dataset_dir = storage.location
    description, manifest = checked_dataset(storage)
    files = {table: shard_files(storage, table) for table in description.table_names}
    splits, scenes = _breakdown(files["steps"])
    return {
        "path": str(dataset_dir), "name": description.name, "dataforge_version": description.dataforge_version,
        "recipe_hash": description.recipe_hash, "content_hash": manifest["content_hash"],
        "counts": manifest["counts"], "skipped_episodes": len(manifest["skipped_episodes"]),
        "tables": {table: _table_report(table_files) for table, table_files in files.items()},
        "splits": splits, "scenes": scenes, "tasks": sorted(description.tasks), "recipe": description.recipe,
        "renderer": description.renderer.to_dict(), "libraries": dict(sorted(description.libraries.items())),
        **({"closed_loop": description.dagger.metrics} if description.dagger is not None else {}),
        "format_defaults": description.format_defaults,
    }


def human_bytes(n: float) -> str:
    """``41_713_852 -> "41.7 MB"`` (powers of 1000, as recipes count them)."""
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if abs(n) < 1000 or unit == "TB":
            return f"{n:.1f} {unit}" if unit != "B" or (n < 10 and n != int(n)) else f"{n:.0f} {unit}"
        n /= 1000.0


def _rows(header: tuple[str, ...], rows: list[tuple], indent: str = "  ") -> list[str]:
    """Columns aligned: the first left, the rest right."""
    cells = [tuple(map(str, header))] + [tuple(map(str, r)) for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    return [indent + "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
            for r in cells]


def format_report(report: dict) -> str:
    """The report as text: identity, counts, bytes per column per table, splits, scenes, the recipe."""
    counts = report["counts"]
    total = sum(t["bytes"] for t in report["tables"].values())
    lines = [f"{report['name']}  ({report['path']})",
             f"built by dataforge {report['dataforge_version']}; recipe {report['recipe_hash'][:12]}, "
             f"content {report['content_hash'][:12]}",
             made_with(report["renderer"], report["libraries"]),
             f"{counts['steps']} step rows, {counts['reasoning']} reasoning rows, {counts['episodes']} episodes, "
             f"{counts['shards']} shards, {human_bytes(total)}"
             + (f"; {report['skipped_episodes']} episodes skipped" if report["skipped_episodes"] else ""),
             f"tasks: {', '.join(report['tasks'])}"]
    if "closed_loop" in report:
        from .dagger import summary_line
        lines.append(f"closed loop: {summary_line(report['closed_loop'])}")
    for name, table in report["tables"].items():
        lines += ["", f"{name}: {table['rows']} rows in {table['files']} files, {human_bytes(table['bytes'])}"]
        lines += _rows(("column", "on disk", "share", "per row", "uncompressed"),
                       [(column, human_bytes(c["bytes"]), f"{100 * c['share']:.1f}%", human_bytes(c["bytes_per_row"]),
                         human_bytes(c["uncompressed"])) for column, c in table["columns"].items()])
    for title, key in (("split", "splits"), ("scene", "scenes")):
        lines += [""] + _rows((title, "episodes", "steps"),
                              [(value, c["episodes"], c["steps"]) for value, c in report[key].items()], indent="")
    if report["format_defaults"]:
        lines += ["", f"filled in by the defaults of inputs.format {report['recipe']['inputs']['format']}:"] + \
            [f"  {path}: {json.dumps(value)}" for path, value in report["format_defaults"].items()]
    recipe = yaml.safe_dump(report["recipe"], sort_keys=False, default_flow_style=False).rstrip().splitlines()
    lines += ["", "recipe:"] + ["  " + line for line in recipe]
    return "\n".join(lines) + "\n"
