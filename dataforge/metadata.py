"""A finished build's metadata: the manifest (every shard's files, rows, bytes and sha256; the content hash),
meta/info.json (what the dataset is) and the dataset card."""
from __future__ import annotations

import hashlib

from . import __version__
from .output_folder import CARD_FILE, INFO_FILE, MANIFEST_FILE, REASONING_DIR, STEPS_DIR
from .recipe import Recipe
from .samples import depth_encoding, reasoning_features, step_features, task_info


def dataset_hash(records: list[dict]) -> str:
    """Content hash of a dataset: sha256 over its shards' file hashes in shard order."""
    h = hashlib.sha256()
    for record in sorted(records, key=lambda r: r["index"]):
        for kind in sorted(record["files"]):
            h.update(record["files"][kind]["sha256"].encode())
    return h.hexdigest()


def _recovery_totals(records: list[dict]) -> dict:
    """The shards' recovery counts added up (``dropped`` per reason)."""
    totals: dict = {}
    for record in records:
        for key, value in record.get("recovery", {}).items():
            if isinstance(value, dict):
                merged = totals.setdefault(key, {})
                for reason, count in value.items():
                    merged[reason] = merged.get(reason, 0) + count
            else:
                totals[key] = totals.get(key, 0) + value
    return totals


def finish_dataset(recipe: Recipe, storage, records: list[dict], skipped: list[dict], digest: str,
                   variant: dict | None = None) -> dict:
    """Write meta/info.json, the dataset card and meta/manifest.json into ``storage`` (the dataset folder),
    the manifest last: a folder with a manifest is a finished dataset. Returns the manifest."""
    from .card import dataset_card

    all_skipped = skipped + [s for r in records for s in r["skipped"]]
    manifest = {
        "content_hash": dataset_hash(records),
        "recipe_hash": digest,
        "counts": {"shards": len(records),
                   "episodes": sum(len(r["episodes"]) for r in records),
                   "steps": sum(r["files"]["steps"]["rows"] for r in records),
                   "reasoning": sum(r["files"]["reasoning"]["rows"] for r in records)},
        "skipped_episodes": all_skipped,
        "shards": records,
    }
    info = {
        "dataforge_version": __version__,
        "name": recipe.name,
        "recipe": recipe.to_dict(),
        "recipe_hash": digest,
        "content_hash": manifest["content_hash"],
        "counts": manifest["counts"],
        "tables": {
            "steps": {"path": f"{STEPS_DIR}/*.parquet",
                      "features": {f.name: f.to_info() for f in step_features(recipe)}},
            "reasoning": {"path": f"{REASONING_DIR}/*.parquet",
                          "features": {f.name: f.to_info() for f in reasoning_features()}},
        },
        "tasks": task_info(recipe),
        "panorama": {"format": recipe.panorama.format,
                     "faces": ["left", "front", "right", "back"] if recipe.panorama.format == "cubemap" else
                     ["equirect"],
                     "depth": "z-depth per face" if recipe.panorama.format == "cubemap" else
                     "euclidean range along each pixel's ray"},
        "depth_encoding": depth_encoding(recipe).to_dict(),
        "conventions": {"frame": "Habitat: Y up, -Z forward at yaw 0, a left turn is +yaw",
                        "quaternion": "[x, y, z, w]", "units": "metres, radians"},
    }
    if variant:
        info["variant"] = variant
    if recipe.recovery.enabled:
        totals = _recovery_totals(records)
        manifest["recovery"] = info["recovery"] = {"config": recipe.to_dict()["recovery"], "counts": totals}
    storage.write_json_atomic(INFO_FILE, info)
    storage.write_text_atomic(CARD_FILE, dataset_card(info))
    storage.write_json_atomic(MANIFEST_FILE, manifest)
    return manifest
