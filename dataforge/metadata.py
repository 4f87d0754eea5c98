"""A finished build's metadata: the manifest (every shard's files, rows, bytes and sha256; the content hash),
meta/info.json (what the dataset is) and the dataset card."""
from __future__ import annotations

from .balance import BALANCE_FILE, write_balance
from .description import INFO, DatasetDescription
from .output_folder import CARD_FILE, MANIFEST_FILE
from .recipe import Recipe
from .shards import dataset_hash


def _totals(records: list[dict], section: str) -> dict:
    """The shards' counts under ``section`` (recovery, dagger) added up (``dropped`` per reason; lists joined)."""
    totals: dict = {}
    for record in records:
        for key, value in record.get(section, {}).items():
            if isinstance(value, dict):
                merged = totals.setdefault(key, {})
                for reason, count in value.items():
                    merged[reason] = merged.get(reason, 0) + count
            elif isinstance(value, list):  # lines naming episodes: sorted, whatever order the shards finished in
                totals[key] = sorted(totals.get(key, []) + value)
            else:
                totals[key] = totals.get(key, 0) + value
    return totals


def _tables(records: list[dict]) -> list[str]:
    """The tables the shards hold (steps, reasoning, and frames where the recipe writes it)."""
    return list(dict.fromkeys(table for record in records for table in record["files"]))


def _split_files(recipe: Recipe, records: list[dict]) -> dict:
    """{table: {split: [file]}}, in shard order: the episode splits are the Hugging Face splits, with one
    name everywhere (rows' ``split``, the card, ``dataforge.open(split=...)``). Every split of the recipe is
    listed, also one whose episodes were all skipped (with no files)."""
    ordered = sorted(records, key=lambda r: r["index"])
    # a custom reader may give episodes splits of their own, beside the recipe's
    splits = dict.fromkeys([*recipe.inputs.split_names, *(r["split"] for r in ordered)])
    return {table: {split: [r["files"][table]["path"] for r in ordered if r["split"] == split]
                    for split in splits} for table in _tables(records)}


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
    recovery = None
    if recipe.recovery.enabled:
        recovery = manifest["recovery"] = {"config": recipe.to_dict()["recovery"],
                                           "counts": _totals(records, "recovery")}
    dagger = None
    if recipe.dagger.enabled:
        from .dagger import summary
        totals = _totals(records, "dagger")
        metrics = {**summary(totals), "policy_calls": totals.get("policy_calls", 0),
                   "policy_observations": totals.get("policy_observations", 0)}
        dagger = manifest["dagger"] = {"config": recipe.to_dict()["dagger"], "metrics": metrics}
    devices = tuple(sorted({r["device"] for r in records if r.get("device")}))
    balance = None
    if recipe.rebalance.by != "none":
        storage.check_inside(BALANCE_FILE)
        steps = [r["files"]["steps"]["path"] for r in sorted(records, key=lambda r: r["index"])]
        balance = write_balance(storage, steps, recipe.rebalance)
    description = DatasetDescription.for_build(recipe, manifest["counts"], manifest["content_hash"], digest,
                                               variant=variant, recovery=recovery, balance=balance, dagger=dagger,
                                               split_files=_split_files(recipe, records), devices=devices,
                                               skipped_episodes=len(all_skipped))
    for name in (MANIFEST_FILE, INFO, CARD_FILE):
        storage.check_inside(name)
    description.write(storage)
    storage.write_text_atomic(CARD_FILE, dataset_card(description))
    storage.write_json_atomic(MANIFEST_FILE, manifest)
    return manifest
