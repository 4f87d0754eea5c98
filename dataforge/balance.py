"""Action rebalancing of a build's step rows (``recipe.rebalance``): how many times each row is a sample, so
that the classes of the action it predicts reach a target ratio, as NaVILA (duplicating samples of the rarer
actions) and a reproduction of NaVid's data (merged actions at 3.5 : 2 : 2 : 1.5 forward : left : right : stop)
balance theirs.

The class of a row is the kind of its first future action (``by: first_action``) or that whole merged
action (``by: merged_action``: "forward 75", "left 45", "stop"). With ``method: duplicate`` the class that is
most over its share keeps its rows and every other class grows to its share by whole copies of its rows and a
seeded draw of rows for the rest; with ``subsample`` the class most under its share keeps its rows and the
others are drawn down to theirs (each row at most once). A class the target leaves out keeps its rows. Each
split of the build is balanced on its own.

The result is an index, ``meta/balance.parquet``: one row per sample, ``sample_id`` (the steps row), ``copy``
(0, 1, ... among that row's samples) and ``label`` (its class), in the steps' order. A duplicate is a
reference to its row, never a second copy of its images: a row's images are stored once, however many
samples it is. ``dataforge.open(DIR, balanced=True)`` and the NaVILA export read through it; meta/info.json
``balance`` and the card have the counts before and after.
"""
from __future__ import annotations

import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

BALANCE_FILE = "meta/balance.parquet"
SCHEMA = pa.schema([("sample_id", pa.string()), ("copy", pa.int32()), ("label", pa.string())])


def action_class(label: dict, by: str) -> str:
    """The class of a row whose first future action is ``label`` ({kind, amount, ...})."""
    if by == "first_action" or label["amount"] is None:
        return label["kind"]
    return f"{label['kind']} {label['amount']:g}"


def target_counts(counts: dict[str, int], target, method: str) -> dict[str, int]:
    """The rows each class has after balancing ``counts`` to ``target`` ("uniform", or {class: weight});
    a class the target does not name keeps its count."""
    weights = {c: 1.0 for c in counts} if target == "uniform" else {c: float(w) for c, w in target.items()
                                                                     if c in counts}
    if not weights:
        return dict(counts)
    ratios = [counts[c] / w for c, w in weights.items()]
    scale = max(ratios) if method == "duplicate" else min(ratios)
    return {c: int(round(scale * weights[c])) if c in weights else n for c, n in counts.items()}


def multiplicities(labels: list[str], targets: dict[str, int], seed: int) -> np.ndarray:
    """(n,) int64: how many samples each row is, so that class c has ``targets[c]`` in all; rows of a class
    get ``targets // rows`` each and one more for a seeded draw of ``targets % rows`` of them."""
    labels_array = np.asarray(labels, dtype=object)
    times = np.zeros(len(labels), np.int64)
    for k, name in enumerate(sorted(targets)):  # sorted: the draw of a class does not depend on dict order
        rows = np.flatnonzero(labels_array == name)
        whole, rest = divmod(targets[name], len(rows))
        times[rows] = whole
        extra = np.random.default_rng([seed, k]).choice(len(rows), size=rest, replace=False)
        times[rows[np.sort(extra)]] += 1
    return times


def balance_index(sample_ids: list[str], labels: list[str], config) -> tuple[pa.Table, dict, dict]:
    """The index table of ``config`` (``recipe.rebalance``) over rows ``sample_ids`` with classes ``labels``,
    and the counts per class before and after."""
    before = {name: labels.count(name) for name in sorted(set(labels))}
    targets = target_counts(before, config.target, config.method)
    times = multiplicities(labels, targets, config.seed)
    ids = np.repeat(np.asarray(sample_ids, dtype=object), times)
    copies = np.concatenate([np.arange(t) for t in times]) if len(times) else np.zeros(0, np.int64)
    table = pa.table({"sample_id": pa.array(ids.tolist(), pa.string()), "copy": pa.array(copies, pa.int32()),
                      "label": pa.array(np.repeat(np.asarray(labels, dtype=object), times).tolist(), pa.string())},
                     schema=SCHEMA)
    return table, before, targets


def write_balance(storage, step_files: list[str], config) -> dict:
    """Write ``BALANCE_FILE`` for the steps rows in ``step_files`` (relative, in order) into ``storage``;
    info.json's ``balance``: the settings and the counts before and after, summed over the splits. Each split
    is balanced on its own (a trainer reads one), so that each has the target's ratio."""
    rows: dict[str, tuple[list, list]] = {}  # split -> (sample ids, labels), the splits in the steps' order
    for name in step_files:
        table = pq.read_table(storage.open_input(name), columns=["sample_id", "split", "actions"])
        for sample_id, split, actions in zip(*(table.column(c).to_pylist() for c in ("sample_id", "split", "actions"))):
            ids, labels = rows.setdefault(split, ([], []))
            ids.append(sample_id)
            labels.append(action_class(actions[0], config.by))
    parts = [balance_index(ids, labels, config) for ids, labels in rows.values()]
    table = pa.concat_tables([part[0] for part in parts]) if parts else balance_index([], [], config)[0]
    before, after = (_summed([part[k] for part in parts]) for k in (1, 2))
    staged = storage.staging_path(BALANCE_FILE)
    staged.parent.mkdir(parents=True, exist_ok=True)
    temp = staged.with_name(f".{staged.name}.{os.getpid()}.tmp")  # a killed writer's is cleaned as the others
    pq.write_table(table, temp)
    os.replace(temp, staged)
    storage.publish(staged, BALANCE_FILE)
    return {"config": config.to_dict(), "file": BALANCE_FILE, "counts_before": before, "counts_after": after}


def _summed(counts: list[dict[str, int]]) -> dict[str, int]:
    """The counts per class of all of ``counts`` together, classes sorted."""
    total: dict[str, int] = {}
    for part in counts:
        for name, n in part.items():
            total[name] = total.get(name, 0) + n
    return dict(sorted(total.items()))
