"""Shuffled reads of a built dataset's steps rows against the shards' row-group size.

    python benchmarks/bench_reads.py build/demo [--row-group-mb 100 16 4 1] [--reads 200]

Rewrites the steps shards of a build once per row-group size (with dataforge's ``ShardWriter``, so with
its codecs, statistics and page index; the rows are the build's own) and measures each layout in a fresh
process: ms per row read in shuffled order (``pyarrow``: the row's row group read and sliced), ms per
``sample_id`` lookup (``pyarrow.dataset`` filter, which prunes row groups by statistics when they exist), ms
per row through ``dataforge.open`` (its row-group index cached per process), and the process's peak
resident memory. The build itself is measured too, as it was written ("as built").
"""
from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def image_bytes(value) -> int:
    """Bytes of encoded images in a row's cell (an image, a list of them, or anything else: 0)."""
    if isinstance(value, dict) and "bytes" in value:
        return len(value["bytes"] or b"")
    if isinstance(value, list):
        return sum(image_bytes(v) for v in value)
    return 0


def rewrite(build: Path, out: Path, row_group_bytes: int) -> None:
    """A copy of ``build`` whose steps shards are rewritten with ``row_group_bytes`` row groups (the
    reasoning table and meta/ are linked, unchanged)."""
    import pyarrow.parquet as pq

    from dataforge.shards import ShardWriter

    (out / "data").mkdir(parents=True)
    (out / "meta").symlink_to((build / "meta").resolve())
    (out / "data" / "reasoning").symlink_to((build / "data" / "reasoning").resolve())
    for path in sorted((build / "data" / "steps").glob("*.parquet")):
        source = pq.ParquetFile(path)
        with ShardWriter(out / "data" / "steps" / path.name, source.schema_arrow, row_group_bytes) as writer:
            for g in range(source.num_row_groups):
                for row in source.read_row_group(g).to_pylist():
                    writer.add(row, sum(image_bytes(v) for v in row.values()))


def measure(dataset: str, reads: int) -> dict:
    """Figures for one dataset folder, in this process (run it in a fresh one)."""
    import resource

    import numpy as np
    import pyarrow.dataset as pads
    import pyarrow.parquet as pq

    files = sorted((Path(dataset) / "data" / "steps").glob("*.parquet"))
    footers = [pq.ParquetFile(f) for f in files]
    places = [(f, g, r) for f, p in enumerate(footers) for g in range(p.num_row_groups)
              for r in range(p.metadata.row_group(g).num_rows)]
    rng = random.Random(0)
    picks = rng.sample(places, min(reads, len(places)))
    start = time.perf_counter()
    ids = []
    for f, g, r in picks:
        row = footers[f].read_row_group(g).slice(r, 1).to_pylist()[0]
        ids.append(row["sample_id"])
    random_ms = (time.perf_counter() - start) / len(picks) * 1e3
    groups = [p.metadata.row_group(g) for p in footers for g in range(p.num_row_groups)]

    table = pads.dataset([str(f) for f in files], format="parquet")
    lookups = ids[:max(1, len(ids) // 10)]
    start = time.perf_counter()
    for sample_id in lookups:
        found = table.to_table(filter=pads.field("sample_id") == sample_id)
        assert found.num_rows == 1, (sample_id, found.num_rows)
    lookup_ms = (time.perf_counter() - start) / len(lookups) * 1e3

    import dataforge
    start = time.perf_counter()
    ds = dataforge.open(dataset)
    open_ms = (time.perf_counter() - start) * 1e3
    order = rng.sample(range(len(ds)), min(reads, len(ds)))
    start = time.perf_counter()
    for i in order:
        ds[i]
    reader_ms = (time.perf_counter() - start) / len(order) * 1e3
    start = time.perf_counter()
    for sample_id in lookups:
        assert ds.lookup(sample_id)["sample_id"] == sample_id
    reader_lookup_ms = (time.perf_counter() - start) / len(lookups) * 1e3
    return {"row_groups": len(groups), "rows_per_group": float(np.mean([g.num_rows for g in groups])),
            "mb_per_group": float(np.mean([g.total_byte_size for g in groups])) / 1e6,
            "random_ms": random_ms, "lookup_ms": lookup_ms, "open_ms": open_ms, "reader_ms": reader_ms,
            "reader_lookup_ms": reader_lookup_ms,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def measure_in_child(dataset: Path, reads: int) -> dict:
    done = subprocess.run([sys.executable, __file__, "--measure", str(dataset), "--reads", str(reads)],
                          check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("build", help="a built dataset folder")
    parser.add_argument("--row-group-mb", type=float, nargs="+", default=[100, 16, 4, 1])
    parser.add_argument("--reads", type=int, default=200, help="rows read in shuffled order per layout")
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.build, args.reads)))
        return
    build = Path(args.build)
    print(f"{'layout':>12} {'groups':>6} {'rows/g':>6} {'MB/g':>6} {'row ms':>7} {'id ms':>7} "
          f"{'open ms':>7} {'ds[i] ms':>8} {'lookup':>7} {'peak RSS MB':>11}")
    with tempfile.TemporaryDirectory(prefix="bench-reads-") as tmp:
        layouts = [("as built", build)]
        for mb in args.row_group_mb:
            out = Path(tmp) / f"rg-{mb:g}"
            rewrite(build, out, int(mb * 1e6))
            layouts.append((f"{mb:g} MB", out))
        for name, folder in layouts:
            m = measure_in_child(folder, args.reads)
            print(f"{name:>12} {m['row_groups']:>6} {m['rows_per_group']:>6.1f} {m['mb_per_group']:>6.1f} "
                  f"{m['random_ms']:>7.1f} {m['lookup_ms']:>7.1f} {m['open_ms']:>7.0f} {m['reader_ms']:>8.1f} "
                  f"{m['reader_lookup_ms']:>7.1f} {m['peak_rss_mb']:>11.0f}", flush=True)


if __name__ == "__main__":
    main()
