"""``dataforge inspect``: counts, bytes per column from the Parquet footers, splits, scenes and the recipe."""
import json
from importlib import metadata

import pyarrow.dataset as ds
import pyarrow.parquet as pq
import yaml

from dataforge.cli import main
from dataforge.inspect_dataset import column_bytes, format_report, human_bytes, inspect_dataset, shard_files


def test_column_bytes_account_for_every_byte_but_the_footer(eco_waypoints):
    dataset_dir, _ = eco_waypoints
    for table in ("steps", "reasoning"):
        for path in shard_files(dataset_dir, table):
            columns = column_bytes([path])
            metadata = pq.ParquetFile(path).metadata
            chunks = [metadata.row_group(g).column(c) for g in range(metadata.num_row_groups)
                      for c in range(metadata.num_columns)]
            end = max((c.dictionary_page_offset or c.data_page_offset) + c.total_compressed_size for c in chunks)
            # a Parquet file is "PAR1", the column chunks back to back, the page index (of the id columns),
            # the footer, its 4-byte length and "PAR1"
            assert sum(c["bytes"] for c in columns.values()) + 4 == end
            page_index = path.stat().st_size - 8 - metadata.serialized_size - end
            assert 0 < page_index < metadata.serialized_size
            assert set(columns) == set(pq.read_schema(path).names)


def test_report_counts_splits_scenes_and_recipe(eco_waypoints):
    dataset_dir, _ = eco_waypoints
    report = inspect_dataset(dataset_dir)
    info = json.loads((dataset_dir / "meta" / "info.json").read_text())
    steps = ds.dataset(dataset_dir / "data" / "steps").to_table(columns=["split", "scene_id", "episode_id"])
    rows_of = {e: steps.filter(ds.field("episode_id") == e).num_rows for e in ("1", "2", "3", "4")}

    assert report["counts"] == {"shards": 2, "episodes": 4, "steps": steps.num_rows, "reasoning": 4}
    assert report["splits"] == {"train": {"episodes": 3, "steps": rows_of["1"] + rows_of["2"] + rows_of["4"]},
                                "val": {"episodes": 1, "steps": rows_of["3"]}}
    assert report["scenes"] == {"copy/house_copy/house_copy.glb": {"episodes": 1, "steps": rows_of["3"]},
                                "demo/house_0/house_0.glb": {"episodes": 3, "steps": steps.num_rows - rows_of["3"]}}
    assert report["recipe"] == info["recipe"]
    assert report["renderer"] == info["renderer"] and report["libraries"] == info["libraries"]
    assert report["recipe"]["inputs"]["format"] == "waypoints_reader:read_waypoints"
    table = report["tables"]["steps"]
    assert table["files"] == 2 and table["rows"] == steps.num_rows
    assert table["bytes"] == sum(p.stat().st_size for p in shard_files(dataset_dir, "steps"))
    shares = [c["share"] for c in table["columns"].values()]
    assert shares == sorted(shares, reverse=True) and abs(sum(shares) - 1) < 1e-9
    assert set(list(table["columns"])[:6]) == {"history", "rgb", "pano_rgb", "next_pano_rgb", "pano_depth",
                                               "next_pano_depth"}  # images dominate


def test_text_report_lists_columns_splits_scenes_and_the_recipe_as_yaml(eco_waypoints):
    dataset_dir, _ = eco_waypoints
    report = inspect_dataset(dataset_dir)
    text = format_report(report)
    lines = [line.split() for line in text.splitlines()]
    assert text.splitlines()[0] == f"waypoints  ({dataset_dir})"
    made_with = next(line for line in text.splitlines() if line.startswith("rendered by "))
    assert made_with.startswith("rendered by raycast on open3d-embree cpu; libraries: ")
    assert f"numpy {metadata.version('numpy')}, " in made_with and f"pyarrow {metadata.version('pyarrow')}" in made_with
    pano = report["tables"]["steps"]["columns"]["pano_rgb"]
    assert ["pano_rgb", *human_bytes(pano["bytes"]).split(), f"{100 * pano['share']:.1f}%",
            *human_bytes(pano["bytes_per_row"]).split(), *human_bytes(pano["uncompressed"]).split()] in lines
    assert ["val", "1", str(report["splits"]["val"]["steps"])] in lines
    assert ["copy/house_copy/house_copy.glb", "1", str(report["scenes"]["copy/house_copy/house_copy.glb"]["steps"])] \
        in lines
    recipe = text.split("\nrecipe:\n")[1]
    assert yaml.safe_load("\n".join(line[2:] for line in recipe.splitlines())) == report["recipe"]


def test_human_bytes_uses_powers_of_1000():
    assert [human_bytes(n) for n in (0, 0.5, 999, 1000, 41_713_852, 3e12)] == \
        ["0 B", "0.5 B", "999 B", "1.0 kB", "41.7 MB", "3.0 TB"]


def test_cli_inspect_prints_text_or_json(eco_cubemap, capsys):
    manifest = json.loads((eco_cubemap / "meta" / "manifest.json").read_text())
    info = json.loads((eco_cubemap / "meta" / "info.json").read_text())
    steps = ds.dataset(eco_cubemap / "data" / "steps").to_table(columns=["episode_id"])
    step_bytes = sum(p.stat().st_size for p in (eco_cubemap / "data" / "steps").glob("*.parquet"))
    episodes = len(set(steps.column("episode_id").to_pylist()))
    assert main(["inspect", str(eco_cubemap)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"{info['recipe']['name']}  ({eco_cubemap})"
    assert lines[1] == f"built by dataforge {info['dataforge_version']}; recipe {info['recipe_hash'][:12]}, " \
                       f"content {manifest['content_hash'][:12]}"
    assert lines[3].startswith(f"{steps.num_rows} step rows, {episodes} reasoning rows, {episodes} episodes, "
                               f"{len(manifest['shards'])} shards, ")
    assert f"steps: {steps.num_rows} rows in {len(list((eco_cubemap / 'data' / 'steps').glob('*.parquet')))} " \
           f"files, {human_bytes(step_bytes)}" in lines
    assert main(["inspect", str(eco_cubemap), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["counts"] == {"shards": len(manifest["shards"]), "episodes": episodes, "steps": steps.num_rows,
                                "reasoning": episodes}
    assert (report["name"], report["path"], report["content_hash"]) == (info["recipe"]["name"], str(eco_cubemap),
                                                                        manifest["content_hash"])
    assert report["recipe"] == info["recipe"] and report["tables"]["steps"]["bytes"] == step_bytes


def test_cli_inspect_of_a_folder_that_is_no_dataset_is_bad_input(tmp_path, capsys):
    assert main(["inspect", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == \
        f"dataforge: error: {tmp_path / 'meta' / 'info.json'}: missing: the folder is not a finished dataforge build"
