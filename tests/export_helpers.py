"""Helpers of the export tests: the steps of a build as plain rows, files of a folder with their bytes."""
from pathlib import Path

import pyarrow.parquet as pq

from dataforge.description import DatasetDescription


def table_rows(dataset_dir: Path, table: str, columns: list[str]) -> list[dict]:
    """Every row of ``table`` (``columns`` only), files in name order."""
    info = DatasetDescription.read(dataset_dir).tables[table]
    return [row for path in sorted(Path(dataset_dir).glob(info.path))
            for row in pq.read_table(path, columns=columns).to_pylist()]


def folder_bytes(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` by its relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


PRIMITIVE_OF = {"forward": 1, "left": 2, "right": 3}


def primitive_actions(merged: list[dict], forward_step_cm: float = 25.0, turn_step_deg: float = 15.0) -> list[int]:
    """Merged action labels ``{kind, amount}`` as the primitive action ids they are made of (a stop of none)."""
    ids = []
    for label in merged:
        if label["kind"] == "stop":
            continue
        step = forward_step_cm if label["kind"] == "forward" else turn_step_deg
        ids += [PRIMITIVE_OF[label["kind"]]] * round(label["amount"] / step)
    return ids

