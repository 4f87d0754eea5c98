"""Where shards run: in this process, in local worker processes (``local``), or as Ray tasks (``ray_cluster``).

Every executor yields ``(records, timings)`` per finished shard and drives one progress bar of samples; it
runs ``worker.shard_work`` and imports nothing else of the build. Shard files are atomic and named by the
plan, so a retried or duplicated shard task is harmless.
"""
from __future__ import annotations


def run_shards(variants, plans, total_samples: int, progress: bool = True, address: str | None = None):
    """Run ``plans`` for the ``(recipe, out_dir)`` variants on the first recipe's executor, yielding
    ``(records, timings)`` (one record per variant) as shards finish."""
    if not plans:
        return
    recipe = variants[0][0]
    if recipe.executor == "ray":
        from .ray_cluster import run_ray
        yield from run_ray(variants, plans, total_samples, progress, address)
    else:
        from .local import run_local
        yield from run_local(variants, plans, total_samples, progress)
