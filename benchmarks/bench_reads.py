"""Shuffled reads of a built dataset's steps rows against the shards' row-group size.

    python benchmarks/bench_reads.py build/demo [--row-group-mb 100 16 4 1] [--reads 200]

Rewrites the steps shards of a build once per row-group size (with dataforge's ``ShardWriter``, so with
its codecs, statistics and page index; the rows are the build's own) and measures each layout with three
readers, each in a fresh process so that its peak resident memory is its own: ``pyarrow`` (a random row: its
row group read and sliced), ``filter`` (a ``sample_id`` lookup through a ``pyarrow.dataset`` filter, which
prunes row groups by statistics where they exist) and ``dataforge`` (``dataforge.open``: random ``ds[i]``
and ``ds.lookup``). The build itself is measured too, as it was written ("as built"). Times are wall and
CPU ms; on a loaded machine the CPU figure is the one to compare.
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


def measure(dataset: str, reader: str, reads: int) -> dict:
    """ms per row (wall and CPU) and this process's peak RSS for one ``reader`` of ``dataset``: "pyarrow"
    (random rows: a row group read and sliced), "filter" (``sample_id`` lookups through a pyarrow.dataset
    filter) or "dataforge" (random ``ds[i]`` and ``ds.lookup`` through ``dataforge.open``). Run it in a fresh
    process, so that the peak is this reader's alone."""
    import pyarrow.parquet as pq

    files = sorted((Path(dataset) / "data" / "steps").glob("*.parquet"))
    footers = [pq.ParquetFile(f) for f in files]
    groups = [p.metadata.row_group(g) for p in footers for g in range(p.num_row_groups)]
    places = [(f, g, r) for f, p in enumerate(footers) for g in range(p.num_row_groups)
              for r in range(p.metadata.row_group(g).num_rows)]
    rng = random.Random(0)
    picks = rng.sample(places, min(reads, len(places)))
    ids = [footers[f].read_row_group(g, columns=["sample_id"]).column(0)[r].as_py() for f, g, r in picks]
    ids = ids[:max(1, len(ids) // 4)]
    figures = {"row_groups": len(groups), "rows_per_group": sum(g.num_rows for g in groups) / len(groups),
               "mb_per_group": sum(g.total_byte_size for g in groups) / len(groups) / 1e6}
    if reader == "pyarrow":
        figures["row"] = timed(lambda place: footers[place[0]].read_row_group(place[1]).slice(place[2], 1)
                               .to_pylist(), picks)
    elif reader == "filter":
        import pyarrow.dataset as pads
        table = pads.dataset([str(f) for f in files], format="parquet")
        figures["lookup"] = timed(lambda sample_id: table.to_table(filter=pads.field("sample_id") == sample_id), ids)
    else:
        import dataforge
        start = time.perf_counter()
        ds = dataforge.open(dataset)
        figures["open_ms"] = (time.perf_counter() - start) * 1e3
        figures["row"] = timed(ds.__getitem__, rng.sample(range(len(ds)), min(reads, len(ds))))
        figures["lookup"] = timed(ds.lookup, ids)
    figures["peak_rss_mb"] = peak_rss_mb()
    return figures


def peak_rss_mb() -> float:
    """This process's peak resident memory (VmHWM, Linux). Not ``ru_maxrss``: Linux carries that over an
    exec from the forked parent, so a child would report at least its parent's peak."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM in /proc/self/status (Linux only)")


def timed(call, items) -> tuple[float, float]:
    """(wall ms, CPU ms) per item of ``call(item)`` over ``items``; CPU time is the fairer figure on a
    machine that other work loads."""
    wall, cpu = time.perf_counter(), time.process_time()
    for item in items:
        call(item)
    return ((time.perf_counter() - wall) / len(items) * 1e3, (time.process_time() - cpu) / len(items) * 1e3)


def measure_in_child(dataset: Path, reader: str, reads: int) -> dict:
    done = subprocess.run([sys.executable, __file__, str(dataset), "--measure", reader, "--reads", str(reads)],
                          check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("build", help="a built dataset folder")
    parser.add_argument("--row-group-mb", type=float, nargs="+", default=[100, 16, 4, 1])
    parser.add_argument("--reads", type=int, default=200, help="rows read in shuffled order per layout")
    parser.add_argument("--measure", choices=["pyarrow", "filter", "dataforge"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.build, args.measure, args.reads)))
        return
    build = Path(args.build)
    print("ms: wall/CPU per row or lookup; RSS: peak MB of the process that read")
    print(f"{'layout':>9} {'groups':>6} {'rows/g':>6} {'MB/g':>5} | {'pyarrow row':>12} {'RSS':>5} | "
          f"{'filter lookup':>13} {'RSS':>5} | {'open ms':>7} {'ds[i]':>11} {'lookup':>11} {'RSS':>5}")
    with tempfile.TemporaryDirectory(prefix="bench-reads-") as tmp:
        layouts = [("as built", build)]
        for mb in args.row_group_mb:
            out = Path(tmp) / f"rg-{mb:g}"
            rewrite(build, out, int(mb * 1e6))
            layouts.append((f"{mb:g} MB", out))
        for name, folder in layouts:
            m = {reader: measure_in_child(folder, reader, args.reads) for reader in ("pyarrow", "filter", "dataforge")}
            p, f, d = m["pyarrow"], m["filter"], m["dataforge"]
            print(f"{name:>9} {p['row_groups']:>6} {p['rows_per_group']:>6.1f} {p['mb_per_group']:>5.1f} | "
                  f"{ms(p['row']):>12} {p['peak_rss_mb']:>5.0f} | {ms(f['lookup']):>13} {f['peak_rss_mb']:>5.0f} | "
                  f"{d['open_ms']:>7.0f} {ms(d['row']):>11} {ms(d['lookup']):>11} {d['peak_rss_mb']:>5.0f}",
                  flush=True)


def ms(figure) -> str:
    return f"{figure[0]:.1f}/{figure[1]:.1f}"


if __name__ == "__main__":
    main()
