"""Recovery rollouts flow into the normal rows: same schema, a `source` column, counts in the metadata."""
import json

import pyarrow.dataset as pads
import pytest
import yaml

from dataforge.builder import build
from dataforge.validate import validate


def recipe_file(folder, **recovery):
    recipe = {"inputs": {"format": "synthetic", "synthetic": {"seed": 1, "episodes": 2}},
              "camera": {"width": 32, "height": 32}, "panorama": {"face_size": 32},
              "recovery": {"enabled": True, "beta": 0.3, "rollouts": 2, "seed": 4, **recovery},
              "output": {"dir": "out"}}
    (folder / "recipe.yaml").write_text(yaml.safe_dump(recipe))
    return folder / "recipe.yaml"


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    folder = tmp_path_factory.mktemp("recovery")
    summary = build(recipe_file(folder), progress=False)
    rows = pads.dataset(folder / "out" / "data" / "steps", format="parquet").to_table(
        columns=["episode_id", "source", "step", "num_steps", "actions_text"]).to_pylist()
    return folder, summary, rows


def test_oracle_and_recovery_rows_share_one_table(mixed):
    folder, summary, rows = mixed
    sources = {r["episode_id"]: r["source"] for r in rows}
    oracle = sorted(e for e, s in sources.items() if s == "oracle")
    recovery = sorted(e for e, s in sources.items() if s == "recovery")
    assert oracle == ["1", "2"]
    assert recovery and all(e.split("-r")[0] in oracle for e in recovery)
    assert validate(folder / "out", progress=False) == []


def test_the_metadata_records_the_perturbation_and_its_counts(mixed):
    folder, summary, rows = mixed
    info = json.loads((folder / "out" / "meta" / "info.json").read_text())
    assert info["recovery"]["config"]["beta"] == 0.3
    counts = info["recovery"]["counts"]
    assert counts["attempted"] == 4 and counts["kept"] + sum(counts["dropped"].values()) == 4
    recovery_rows = [r for r in rows if r["source"] == "recovery"]
    assert counts["kept"] == len({r["episode_id"] for r in recovery_rows})


def test_the_same_seed_gives_the_same_dataset_and_another_seed_another(mixed, tmp_path):
    _, summary, _ = mixed
    (tmp_path / "same").mkdir()
    (tmp_path / "other").mkdir()
    assert build(recipe_file(tmp_path / "same"), progress=False).content_hash == summary.content_hash
    assert build(recipe_file(tmp_path / "other", seed=5), progress=False).content_hash != summary.content_hash


def test_recovery_only_drops_the_oracle_rows(tmp_path):
    build(recipe_file(tmp_path, keep_oracle=False, rollouts=1), progress=False)
    table = pads.dataset(tmp_path / "out" / "data" / "steps", format="parquet").to_table(columns=["source"])
    assert set(table.column("source").to_pylist()) == {"recovery"}
