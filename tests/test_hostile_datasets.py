"""A dataset folder is untrusted input: every reader (export, inspect, preview, dataforge.open) checks it against
its manifest and refuses, in one line naming what is missing, a folder that lost a shard or whose metadata
points outside it (before, an export of a build whose shard was deleted exited 0 with the episodes of the
other shards only, and ``tables.steps.path: ../victim/*.parquet`` read another dataset's rows)."""
import json
import os
import shutil

import pytest

import dataforge
from dataforge.builder import build
from dataforge.errors import InputError
from dataforge.recipe import load_recipe
from build_helpers import DEMO_RECIPE
from hostile_helpers import dataforge as run, refused

# three episodes, one per shard (1-byte shards), 32 px: a few seconds to build once for the module
THREE_SHARDS = {"inputs.synthetic.episodes": 3, "inputs.limit": 3, "panorama.face_size": 32, "camera.width": 32,
                "camera.height": 32, "history.frames": 2, "output.shard_bytes": 1}
READERS = {
    "export": lambda dataset, tmp: ("export", dataset, "--to", "lerobot", tmp / "exported"),
    "inspect": lambda dataset, tmp: ("inspect", dataset),
    "preview": lambda dataset, tmp: ("preview", dataset, "-o", tmp / "preview.png"),
}


@pytest.fixture(scope="module")
def three_shards(tmp_path_factory, eco_cache):
    out = tmp_path_factory.mktemp("three_shards") / "dataset"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DATAFORGE_CACHE", str(eco_cache))
        build(load_recipe(DEMO_RECIPE).with_overrides(out=out, overrides=THREE_SHARDS), progress=False)
    return out


@pytest.fixture
def dataset(three_shards, tmp_path):
    """A copy of the three-shard build to damage."""
    return shutil.copytree(three_shards, tmp_path / "dataset", symlinks=True)


def edit_json(path, edit) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def test_the_build_has_three_shards_that_every_reader_reads(three_shards, tmp_path):
    assert len(list((three_shards / "data" / "steps").glob("*.parquet"))) == 3
    for command in READERS.values():
        code, err, _ = run(*command(three_shards, tmp_path))
        assert code == 0, err


@pytest.mark.parametrize("reader", sorted(READERS))
def test_every_reader_refuses_a_dataset_whose_shard_was_deleted(dataset, tmp_path, reader):
    (dataset / "data" / "steps" / "shard-00001.parquet").unlink()
    refused(run(*READERS[reader](dataset, tmp_path)), f"{dataset}/meta/manifest.json: shards[1].files.steps: "
                                                      "data/steps/shard-00001.parquet is missing")
    assert not (tmp_path / "exported").exists() and not (tmp_path / "preview.png").exists()


def test_dataforge_open_refuses_a_dataset_whose_shard_was_deleted(dataset):
    (dataset / "data" / "reasoning" / "shard-00002.parquet").unlink()
    with pytest.raises(InputError, match=r"shards\[2\]\.files\.reasoning: data/reasoning/shard-00002.parquet is "
                                         "missing"):
        dataforge.open(dataset)  # the steps table is refused too: the dataset is incomplete


@pytest.mark.parametrize("damage, message", [
    (lambda shard: shard.write_bytes(shard.read_bytes()[:1000]), "is 1000 bytes, the manifest says"),
    (lambda shard: (shard.unlink(), shard.mkdir()), "is missing (or not a regular file)"),
    (lambda shard: (shard.unlink(), os.mkfifo(shard)), "is missing (or not a regular file)"),
], ids=["cut short", "a folder", "a fifo"])
def test_a_shard_cut_short_or_not_a_file_is_refused_by_export(dataset, tmp_path, damage, message):
    damage(dataset / "data" / "steps" / "shard-00000.parquet")
    refused(run(*READERS["export"](dataset, tmp_path)), "shards[0].files.steps: data/steps/shard-00000.parquet",
            message)
    assert not (tmp_path / "exported").exists()


def test_a_shard_whose_footer_disagrees_with_the_manifest_is_refused(dataset, three_shards):
    """The file's size is the recorded one, its row count (read from the Parquet footer alone) is not."""
    def one_row_more(data):
        data["shards"][0]["files"]["steps"]["rows"] += 1
        data["counts"]["steps"] += 1

    edit_json(dataset / "meta" / "manifest.json", one_row_more)
    edit_json(dataset / "meta" / "info.json", lambda info: info["counts"].update(steps=info["counts"]["steps"] + 1))
    with pytest.raises(InputError, match=r"shards\[0\]\.files\.steps: data/steps/shard-00000.parquet holds \d+ rows, "
                                         r"the manifest says \d+"):
        dataforge.open(dataset)


def test_hashes_are_checked_on_request(dataset):
    shard = dataset / "data" / "steps" / "shard-00000.parquet"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside a data page: size and footer stay as recorded
    shard.write_bytes(bytes(data))
    assert len(dataforge.open(dataset)) > 0  # the cheap checks pass
    with pytest.raises(InputError, match="data/steps/shard-00000.parquet: sha256 differs from the manifest"):
        dataforge.open(dataset, verify_hashes=True)


def test_a_record_edited_in_the_manifest_is_refused(dataset):
    def other_hash(data):
        data["shards"][0]["files"]["steps"]["sha256"] = "0" * 64

    edit_json(dataset / "meta" / "manifest.json", other_hash)
    with pytest.raises(InputError, match="content_hash: does not match"):
        dataforge.open(dataset)


def test_an_unlisted_shard_file_is_refused(dataset, tmp_path):
    shutil.copy(dataset / "data" / "steps" / "shard-00000.parquet", dataset / "data" / "steps" / "shard-00009.parquet")
    refused(run(*READERS["inspect"](dataset, tmp_path)), "meta/info.json: tables.steps.path: "
            "data/steps/shard-00009.parquet is not listed in meta/manifest.json")


def test_validate_still_reports_a_deleted_shard(dataset):
    (dataset / "data" / "steps" / "shard-00001.parquet").unlink()
    code, _, out = run("validate", dataset, "--no-images")
    assert code == 1 and "data/steps/shard-00001.parquet: missing" in out


# ------------------------------------------------------------------ paths that lead outside the dataset

@pytest.fixture
def victim(three_shards, tmp_path):
    """Another dataset's step files, beside the dataset: nothing may read them through the dataset."""
    return shutil.copytree(three_shards / "data" / "steps", tmp_path / "victim")


@pytest.mark.parametrize("pattern", ["../victim/*.parquet", "{victim}/*.parquet", "data/../../victim/*.parquet"])
@pytest.mark.parametrize("reader", ["export", "inspect"])
def test_a_table_path_outside_the_dataset_is_refused(dataset, victim, tmp_path, pattern, reader):
    pattern = pattern.format(victim=victim)
    edit_json(dataset / "meta" / "info.json", lambda info: info["tables"]["steps"].update(path=pattern))
    refused(run(*READERS[reader](dataset, tmp_path)), f"{dataset}/meta/info.json: tables.steps.path: "
                                                      f"{pattern!r} leads outside the dataset folder")
    with pytest.raises(InputError, match="tables.steps.path"):
        dataforge.open(dataset)


def test_a_manifest_path_outside_the_dataset_is_refused(dataset, victim, tmp_path):
    edit_json(dataset / "meta" / "manifest.json",
              lambda data: data["shards"][0]["files"]["steps"].update(path="../victim/shard-00000.parquet"))
    refused(run(*READERS["export"](dataset, tmp_path)), "meta/manifest.json: shards[0].files.steps.path: "
                                                        "'../victim/shard-00000.parquet' leads outside")


def test_a_symlink_out_of_the_dataset_is_refused(dataset, victim, tmp_path):
    shutil.rmtree(dataset / "data" / "steps")
    (dataset / "data" / "steps").symlink_to(victim, target_is_directory=True)
    for reader in ("export", "preview"):
        refused(run(*READERS[reader](dataset, tmp_path)), "meta/manifest.json: shards[0].files.steps.path: "
                                                          "'data/steps/shard-00000.parquet' leads outside")
    with pytest.raises(InputError, match="leads outside the dataset folder"):
        dataforge.open(dataset)


def test_a_split_file_outside_the_dataset_is_refused(dataset, victim):
    edit_json(dataset / "meta" / "info.json", lambda info: info["tables"]["steps"].update(
        split_files={"demo": ["../victim/shard-00000.parquet"]}))
    with pytest.raises(InputError, match=r"tables\.steps\.split_files\.demo\[0\]: '\.\./victim/shard-00000.parquet' "
                                         "leads outside"):
        dataforge.open(dataset)


def test_a_shard_replaced_by_parquet_of_other_columns_is_refused_before_a_row_is_read(dataset, tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    shard = dataset / "data" / "steps" / "shard-00000.parquet"
    rows = pq.ParquetFile(shard).metadata.num_rows
    pq.write_table(pa.table({"x": list(range(rows))}), shard)  # the recorded row count, another schema
    edit_json(dataset / "meta" / "manifest.json",
              lambda m: m["shards"][0]["files"]["steps"].update(bytes=shard.stat().st_size))
    refused(run(*READERS["export"](dataset, tmp_path)), "shards[0].files.steps: data/steps/shard-00000.parquet "
                                                        "holds columns ['x'], not the table's")  # was KeyError
    assert not (tmp_path / "exported").exists()


@pytest.mark.parametrize("edit, message", [
    (lambda m: m["shards"][0].update(episodes=5), "shards[0].episodes: not a list of episode ids"),
    (lambda m: m["shards"][0]["files"]["steps"].update(path="data/steps/\0x"), "shards[0].files.steps.path: "),
], ids=["episodes a number", "a path with a NUL"])
def test_a_mistyped_manifest_record_is_one_line(dataset, tmp_path, edit, message):
    edit_json(dataset / "meta" / "manifest.json", edit)  # was a TypeError / ValueError, exit 1
    refused(run(*READERS["inspect"](dataset, tmp_path)), "meta/manifest.json: " + message)


@pytest.mark.parametrize("target", ["data/steps/shard-00000.parquet", "meta/manifest.json", "preview.png"])
def test_preview_refuses_to_write_into_the_dataset_it_shows(dataset, target):
    before = (dataset / target).read_bytes() if (dataset / target).exists() else None
    refused(run("preview", dataset, "-o", dataset / target), f"{dataset / target}: --output: is inside the dataset "
                                                              "folder")  # was exit 0, a shard overwritten
    assert ((dataset / target).read_bytes() if (dataset / target).exists() else None) == before
    assert dataforge.open(dataset) is not None


@pytest.mark.parametrize("edit, message", [
    (lambda m: m["recipe"]["camera"].update(width=-5), "recipe: camera.width: must be >= 8"),
    (lambda m: m["recipe"]["camera"].pop("height"), "recipe.camera.height: missing"),
    (lambda m: m["recipe"].pop("license"), "recipe.license: missing"),
], ids=["a bad value", "a missing camera key", "a missing section"])
def test_a_recorded_recipe_edited_in_info_json_is_refused(dataset, tmp_path, edit, message):
    edit_json(dataset / "meta" / "info.json", edit)  # was KeyError, exit 1, in the exporters
    refused(run(*READERS["export"](dataset, tmp_path)), f"{dataset}/meta/info.json: {message}")
    assert not (tmp_path / "exported").exists()
