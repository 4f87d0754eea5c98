"""Action rebalancing (recipe ``rebalance``, ``dataforge.balance``): the counts it aims at, a build's balance
index and what reads it, and rebalancing as an axis of ``dataforge ablate``."""
import json
from collections import Counter

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

import dataforge
from dataforge.ablate import ablate
from dataforge.balance import action_class, multiplicities, target_counts
from dataforge.errors import InputError
from dataforge.validate import validate
from dataforge.exports import export
from export_helpers import table_rows

NAVID = {"forward": 3.5, "left": 2, "right": 2, "stop": 1.5}  # the NaVid reproduction's merged-action ratio


def test_duplicating_grows_every_class_to_the_share_of_the_one_most_over_its_share():
    counts = {"forward": 10, "left": 4, "right": 3, "stop": 2}
    # 10 / 3.5 = 2.86 rows per unit of weight is the most: forward stays, the others grow to 2.86 x weight
    assert target_counts(counts, NAVID, "duplicate") == {"forward": 10, "left": 6, "right": 6, "stop": 4}
    # 2 / 1.5 = 1.33 is the least: stop stays, the others are drawn down to 1.33 x weight
    assert target_counts(counts, NAVID, "subsample") == {"forward": 5, "left": 3, "right": 3, "stop": 2}
    assert target_counts(counts, "uniform", "duplicate") == {"forward": 10, "left": 10, "right": 10, "stop": 10}
    assert target_counts(counts, "uniform", "subsample") == {"forward": 2, "left": 2, "right": 2, "stop": 2}
    # a class the target leaves out keeps its rows
    assert target_counts({**counts, "look_up": 7}, NAVID, "duplicate")["look_up"] == 7


def test_multiplicities_hit_the_targets_and_are_seeded():
    labels = ["forward"] * 10 + ["left"] * 4 + ["stop"] * 2
    targets = {"forward": 10, "left": 6, "stop": 5}
    times = multiplicities(labels, targets, seed=0)
    assert times[:10].tolist() == [1] * 10  # forward kept as it is
    assert times[10:14].sum() == 6 and set(times[10:14].tolist()) == {1, 2}  # each left once, two of them twice
    assert times[14:].tolist() in ([3, 2], [2, 3])
    assert np.array_equal(multiplicities(labels, targets, seed=0), times)
    draws = {tuple(multiplicities(labels, targets, seed=s)[10:14]) for s in range(20)}
    assert len(draws) > 1  # the seed picks which rows get the extra copies
    down = multiplicities(labels, {"forward": 3, "left": 2, "stop": 2}, seed=1)
    assert down[:10].sum() == 3 and set(down.tolist()) <= {0, 1}  # subsampling keeps a row at most once


def test_a_row_is_classed_by_its_first_action_or_the_whole_merged_action():
    forward, stop = {"kind": "forward", "amount": 75.0, "unit": "cm"}, {"kind": "stop", "amount": None, "unit": None}
    assert [action_class(forward, "first_action"), action_class(stop, "first_action")] == ["forward", "stop"]
    assert [action_class(forward, "merged_action"), action_class(stop, "merged_action")] == ["forward 75", "stop"]


def test_a_bad_rebalance_setting_is_one_line_naming_its_key():
    from pathlib import Path

    from dataforge.recipe import RecipeError, load_recipe

    demo = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml")
    with pytest.raises(RecipeError) as err:
        demo.with_overrides(overrides={"rebalance.target": {"forward": -1, "stop": 1}})
    assert str(err.value).endswith("rebalance.target.forward: a weight must be a number > 0, got -1")
    with pytest.raises(RecipeError, match="rebalance.method: expected one of 'duplicate', 'subsample'"):
        demo.with_overrides(overrides={"rebalance.method": "oversample"})


def test_a_target_class_no_row_can_have_is_refused_when_the_recipe_loads():
    from pathlib import Path

    from dataforge.recipe import RecipeError, load_recipe

    demo = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml")
    with pytest.raises(RecipeError) as err:  # a typo would leave the build unbalanced without a word
        demo.with_overrides(overrides={"rebalance.by": "first_action", "rebalance.target": {"fwd": 1, "stop": 1}})
    assert str(err.value).endswith("rebalance.target.fwd: not an action kind; by first_action the classes are "
                                   "forward, left, right, look_up, look_down, stop")
    with pytest.raises(RecipeError, match=r"rebalance\.target\.forward: not a merged action; .* 'forward 75'"):
        demo.with_overrides(overrides={"rebalance.by": "merged_action", "rebalance.target": {"forward": 1}})
    with pytest.raises(RecipeError, match=r"rebalance\.target\.left 45\.0: not a merged action"):
        demo.with_overrides(overrides={"rebalance.by": "merged_action", "rebalance.target": {"left 45.0": 1}})
    merged = demo.with_overrides(overrides={"rebalance.by": "merged_action",
                                            "rebalance.target": {"forward 75": 3.5, "left 22.5": 2, "stop": 1.5}})
    assert merged.rebalance.target == {"forward 75": 3.5, "left 22.5": 2, "stop": 1.5}


def test_each_split_is_balanced_on_its_own(tmp_path, monkeypatch):
    from dataforge.builder import build
    from dataforge.recipe import load_recipe

    monkeypatch.setenv("DATAFORGE_CACHE", str(tmp_path / "cache"))
    (tmp_path / "recipe.yaml").write_text(yaml.safe_dump({
        "inputs": {"format": "synthetic", "splits": ["train", "val_seen"], "synthetic": {"episodes": 3},
                   "limit": 2},
        "camera": {"width": 16, "height": 16}, "panorama": {"enabled": False}, "tasks": ["action"],
        "history": {"frames": 1}, "rebalance": {"by": "first_action", "target": NAVID}}))
    build(load_recipe(tmp_path / "recipe.yaml").with_overrides(out=tmp_path / "out"), progress=False)
    rows = table_rows(tmp_path / "out", "steps", ["sample_id", "split", "actions"])
    index = pq.read_table(tmp_path / "out" / "meta" / "balance.parquet").to_pylist()
    split_of = {r["sample_id"]: r["split"] for r in rows}

    for split in ("train", "val_seen"):
        before = Counter(r["actions"][0]["kind"] for r in rows if r["split"] == split)
        after = Counter(r["label"] for r in index if split_of[r["sample_id"]] == split)
        units = max(before[kind] / weight for kind, weight in NAVID.items())  # the class most over its share
        assert after == {kind: round(units * weight) for kind, weight in NAVID.items()}, split
    info = json.loads((tmp_path / "out" / "meta" / "info.json").read_text())
    assert info["balance"]["counts_after"] == dict(sorted(Counter(r["label"] for r in index).items()))
    assert validate(tmp_path / "out", progress=False) == []


@pytest.fixture(scope="module")
def balanced_pair(tmp_path_factory):
    """Two ablation variants of the tiny demo, rebalanced uniformly by duplicating and by subsampling, and
    the unbalanced base: {name: dataset folder}."""
    root = tmp_path_factory.mktemp("balance")
    base = {"inputs": {"format": "synthetic", "limit": 2, "synthetic": {"seed": 0, "episodes": 2}},
            "camera": {"width": 32, "height": 24}, "panorama": {"enabled": False}, "tasks": ["action"],
            "history": {"frames": 2}, "rebalance": {"by": "first_action", "target": "uniform", "seed": 3}}
    (root / "base.yaml").write_text(yaml.safe_dump(base))
    (root / "spec.yaml").write_text(yaml.safe_dump({
        "base": "base.yaml", "output": "out",
        "grid": {"rebalance.method": ["duplicate", "subsample"]},
        "variants": [{"name": "unbalanced", "set": {"rebalance.by": "none"}}]}))
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DATAFORGE_CACHE", str(root / "cache"))
        study = ablate(root / "spec.yaml", progress=False, previews=False)
    return {r.variant.name: r.out_dir for r in study.results}, study


def test_rebalancing_is_an_ablation_axis_that_shares_the_renders(balanced_pair):
    folders, study = balanced_pair
    assert sorted(folders) == ["duplicate", "subsample", "unbalanced"]
    assert study.render_groups == 1  # one render of every pose for all three
    shards = {name: sorted((folder / "data" / "steps").glob("*.parquet")) for name, folder in folders.items()}
    # the steps rows, images and all, are the same bytes in every variant: duplicates store no image twice
    for name in ("duplicate", "subsample"):
        assert [p.read_bytes() for p in shards[name]] == [p.read_bytes() for p in shards["unbalanced"]]


@pytest.mark.parametrize("method", ["duplicate", "subsample"])
def test_a_balanced_build_lists_its_samples_and_counts_before_and_after(balanced_pair, method):
    folders, _ = balanced_pair
    folder = folders[method]
    rows = table_rows(folder, "steps", ["sample_id", "actions"])
    before = Counter(r["actions"][0]["kind"] for r in rows)
    info = json.loads((folder / "meta" / "info.json").read_text())
    balance = info["balance"]
    assert balance["counts_before"] == dict(sorted(before.items()))
    level = max(before.values()) if method == "duplicate" else min(before.values())
    assert balance["counts_after"] == {kind: level for kind in sorted(before)}
    assert balance["config"] == {"by": "first_action", "target": "uniform", "method": method, "seed": 3}

    index = pq.read_table(folder / "meta" / "balance.parquet").to_pylist()
    kinds = {r["sample_id"]: r["actions"][0]["kind"] for r in rows}
    assert Counter(kinds[r["sample_id"]] for r in index) == Counter(balance["counts_after"])
    assert all(r["label"] == kinds[r["sample_id"]] for r in index)
    copies = Counter(r["sample_id"] for r in index)
    assert [r["copy"] for r in index] == [c for sid in dict.fromkeys(r["sample_id"] for r in index)
                                          for c in range(copies[sid])]

    data = dataforge.open(folder, balanced=True)
    assert len(data) == len(index) and [data[i]["sample_id"] for i in range(len(data))] == \
        [r["sample_id"] for r in index]
    assert Counter(row["actions"][0]["kind"] for row in (data[i] for i in range(len(data)))) == \
        Counter(balance["counts_after"])
    assert len(dataforge.open(folder)) == len(rows)  # unbalanced reads are every row once
    assert validate(folder, progress=False) == []

    card = (folder / "README.md").read_text()
    (line,) = [line for line in card.splitlines() if line.startswith("- action balance:")]
    assert f"by first_action to uniform, by {method} (seed 3)" in line
    assert ", ".join(f"{k} {n}" for k, n in sorted(before.items())) in line


def test_the_navila_export_repeats_a_duplicated_sample_and_shares_its_frames(balanced_pair, tmp_path):
    folders, _ = balanced_pair
    summary = export(folders["duplicate"], "navila", tmp_path / "dup", progress=False)
    export(folders["unbalanced"], "navila", tmp_path / "plain", progress=False)
    records = json.loads((tmp_path / "dup" / "demo" / "annotations.json").read_text())
    index = pq.read_table(folders["duplicate"] / "meta" / "balance.parquet").to_pylist()
    assert [(r["sample_id"], r["copy"]) for r in records] == [(r["sample_id"], r["copy"]) for r in index]
    assert summary.endswith("(balanced: meta/balance.parquet)")
    frame_files = sorted(p.relative_to(tmp_path / "dup") for p in (tmp_path / "dup").rglob("*.jpg"))
    assert frame_files == sorted(p.relative_to(tmp_path / "plain") for p in (tmp_path / "plain").rglob("*.jpg"))


def test_validate_checks_the_balance_index_against_the_steps(balanced_pair, tmp_path):
    import shutil

    import pyarrow as pa

    folder = shutil.copytree(balanced_pair[0]["duplicate"], tmp_path / "copy")
    index = pq.read_table(folder / "meta" / "balance.parquet")
    pq.write_table(index.slice(1), folder / "meta" / "balance.parquet")  # one sample fewer
    (problem,) = validate(folder, progress=False)
    assert problem.startswith("meta/balance.parquet: {") and "balance.counts_after says" in problem
    stray = index.set_column(0, "sample_id", pa.array(["demo/99/0"] + index.column(0).to_pylist()[1:]))
    pq.write_table(stray, folder / "meta" / "balance.parquet")
    assert validate(folder, progress=False) == ["meta/balance.parquet: samples of no steps row: ['demo/99/0']"]


def test_balanced_reads_of_a_build_without_rebalance_are_refused(eco_cubemap):
    with pytest.raises(InputError, match="balance: no balance index of table steps"):
        dataforge.open(eco_cubemap, balanced=True)
