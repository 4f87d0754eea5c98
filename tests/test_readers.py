"""The shards read with the usual tools: Hugging Face datasets, pyarrow.dataset, DuckDB and Polars."""
import json
import shutil
from importlib import metadata

import numpy as np
import pyarrow.dataset as ds
import pytest
import yaml

import dataforge
from dataforge.images import decode_image


def manifest(dataset_dir):
    return json.loads((dataset_dir / "meta" / "manifest.json").read_text())


def step_files(dataset_dir):
    return sorted(str(p) for p in (dataset_dir / "data" / "steps").glob("*.parquet"))


def as_array(pil_image):
    return np.asarray(pil_image.convert("RGB"))


def first_raw_row(dataset_dir):
    return ds.dataset(dataset_dir / "data" / "steps").head(1).to_pylist()[0]


def test_load_dataset_parquet_decodes_images_and_image_lists(eco_cubemap, tmp_path):
    datasets = pytest.importorskip("datasets")
    steps = datasets.load_dataset("parquet", data_files=step_files(eco_cubemap), split="train",
                                  cache_dir=str(tmp_path))
    assert steps.num_rows == manifest(eco_cubemap)["counts"]["steps"]
    row, raw = steps[0], first_raw_row(eco_cubemap)
    assert row["sample_id"] == raw["sample_id"]
    assert row["rgb"].size == (48, 36)  # PIL size is (width, height)
    assert [face.size for face in row["pano_rgb"]] == [(40, 40)] * 4
    # depth is PNG, so the PIL decode is exact; RGB is JPEG, so decoders may differ by a level or two
    for face, raw_face in zip(row["pano_depth"], raw["pano_depth"]):
        np.testing.assert_array_equal(as_array(face), decode_image(raw_face["bytes"]))
    jpeg_difference = np.abs(as_array(row["rgb"]).astype(int) - decode_image(raw["rgb"]["bytes"]))
    assert jpeg_difference.max() <= 8
    middle = steps[steps.num_rows // 2]
    assert len(middle["history"]) == len(middle["history_steps"]) > 0
    assert middle["actions"][0]["text"] == middle["actions_text"].split(", ")[0]


def test_load_dataset_streams(eco_cubemap):
    datasets = pytest.importorskip("datasets")
    stream = datasets.load_dataset("parquet", data_files=step_files(eco_cubemap), split="train", streaming=True)
    rows = list(stream)
    assert len(rows) == manifest(eco_cubemap)["counts"]["steps"]
    assert rows[-1]["next_pano_rgb"][3].size == (40, 40)
    assert rows[-1]["actions"][0]["kind"] == "stop"


def test_load_dataset_of_the_folder_reads_the_card_configs(eco_cubemap, tmp_path):
    datasets = pytest.importorskip("datasets")
    counts = manifest(eco_cubemap)["counts"]
    # the Hugging Face split is the episodes' split: the name in every row, and the one dataforge.open takes
    steps = datasets.load_dataset(str(eco_cubemap), split="demo", cache_dir=str(tmp_path))
    assert steps.num_rows == counts["steps"] == len(dataforge.open(eco_cubemap, split="demo"))
    assert set(steps["split"]) == {"demo"} and "pano_rgb" in steps.column_names
    with pytest.raises(ValueError, match="Unknown split"):
        datasets.load_dataset(str(eco_cubemap), split="train", cache_dir=str(tmp_path))
    reasoning = datasets.load_dataset(str(eco_cubemap), "reasoning", split="demo", cache_dir=str(tmp_path))
    assert reasoning.num_rows == counts["episodes"]
    assert {frame.size for frame in reasoning[0]["frames"]} == {(48, 36)}
    streamed = datasets.load_dataset(str(eco_cubemap), "reasoning", split="demo", streaming=True)
    assert [r["sample_id"] for r in streamed] == reasoning["sample_id"]


def test_card_header_names_both_tables_by_their_files(eco_cubemap):
    card = (eco_cubemap / "README.md").read_text()
    header = yaml.safe_load(card.split("---\n")[1])
    configs = {c["config_name"]: c for c in header["configs"]}
    assert set(configs) == {"steps", "reasoning"} and configs["steps"]["default"] is True
    shards = manifest(eco_cubemap)["shards"]
    for name, config in configs.items():
        (data_files,) = config["data_files"]
        assert data_files["split"] == "demo"
        assert data_files["path"] == [s["files"][name]["path"] for s in shards]
    assert "'palette'" not in card  # the card summarises the depth encoding; the palette is in info.json


def test_the_card_says_what_made_the_bytes_the_renderer_and_the_libraries(eco_cubemap):
    card = (eco_cubemap / "README.md").read_text()
    (line,) = [line for line in card.splitlines() if line.startswith("- rendered by ")]
    assert line.startswith("- rendered by raycast on open3d-embree cpu; libraries: ")
    assert f"numpy {metadata.version('numpy')}, " in line and f"trimesh {metadata.version('trimesh')}" in line


def test_pyarrow_dataset_filters_by_split_scene_and_episode(eco_waypoints):
    dataset_dir, _ = eco_waypoints
    steps = ds.dataset(dataset_dir / "data" / "steps")
    columns = ["episode_id", "step", "num_steps"]
    val = steps.to_table(columns=columns, filter=ds.field("split") == "val").to_pylist()
    assert {r["episode_id"] for r in val} == {"3"}
    assert sorted(r["step"] for r in val) == list(range(val[0]["num_steps"]))
    house = steps.to_table(columns=columns, filter=ds.field("scene_id") == "demo/house_0/house_0.glb")
    assert set(house["episode_id"].to_pylist()) == {"1", "2", "4"}
    one = steps.to_table(columns=columns, filter=(ds.field("episode_id") == "2") & (ds.field("step") < 3))
    assert sorted(one["step"].to_pylist()) == [0, 1, 2]
    assert steps.count_rows() == manifest(dataset_dir)["counts"]["steps"]


def test_pyarrow_dataset_ignores_a_shard_still_being_written(eco_cubemap, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(eco_cubemap, copy)
    (copy / "data" / "steps" / ".shard-00001.parquet.tmp").write_bytes(b"PAR1 half a file")
    assert ds.dataset(copy / "data" / "steps").count_rows() == manifest(eco_cubemap)["counts"]["steps"]


def test_duckdb_counts_rows_per_split_and_reads_image_bytes(eco_waypoints):
    duckdb = pytest.importorskip("duckdb")
    dataset_dir, _ = eco_waypoints
    steps = f"read_parquet('{dataset_dir}/data/steps/*.parquet')"
    db = duckdb.connect()
    per_split = dict(db.execute(f"select split, count(*) from {steps} group by split").fetchall())
    expected = ds.dataset(dataset_dir / "data" / "steps").to_table(columns=["split"])["split"].value_counts()
    assert per_split == {v["values"]: v["counts"] for v in expected.to_pylist()}
    [(jpeg_start, faces)] = db.execute(f"select rgb.bytes[1:2], len(pano_rgb) from {steps} limit 1").fetchall()
    assert jpeg_start == b"\xff\xd8" and faces == 4


def test_polars_reads_lists_of_image_structs(eco_waypoints):
    pl = pytest.importorskip("polars")
    dataset_dir, _ = eco_waypoints
    frame = pl.read_parquet(step_files(dataset_dir), columns=["scene_id", "episode_id", "pano_rgb"])
    per_scene = dict(frame.group_by("scene_id").agg(pl.col("episode_id").n_unique()).iter_rows())
    assert per_scene == {"demo/house_0/house_0.glb": 3, "copy/house_copy/house_copy.glb": 1}
    faces = frame["pano_rgb"][0]
    assert len(faces) == 4 and decode_image(faces[0]["bytes"]).shape == (32, 32, 3)


def test_a_synthetic_build_of_split_train_is_split_train_everywhere(eco_small, tmp_path, monkeypatch):
    datasets = pytest.importorskip("datasets")
    from pathlib import Path

    from dataforge.builder import build
    from dataforge.recipe import load_recipe

    monkeypatch.setenv("DATAFORGE_CACHE", str(tmp_path / "cache"))
    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml").with_overrides(
        out=tmp_path / "out", overrides={**eco_small, "inputs.split": "train", "inputs.limit": 1,
                                         "panorama.enabled": False, "tasks": ["action"]})
    build(recipe, progress=False)
    rows = dataforge.open(tmp_path / "out", split="train")
    steps = datasets.load_dataset(str(tmp_path / "out"), split="train", cache_dir=str(tmp_path / "hf"))
    assert len(rows) == steps.num_rows > 0 and set(steps["split"]) == {"train"}
    assert rows[0]["sample_id"].startswith("train/")
