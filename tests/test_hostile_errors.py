"""Every entry point's bad input ends in one line naming the file and the field, exit 2, never a bare exception
name with exit 1 (before: ArrowInvalid for ``output.dir: s3://``, which also built into a local folder named
``s3:``; OSError for an unreachable store; IsADirectoryError, NotADirectoryError, UnicodeDecodeError,
RecursionError for hostile dataset folders and unusable output paths)."""
import shutil

import pytest

from build_helpers import demo_cache, run_cli, small_recipe  # noqa: F401 - demo_cache: the session's demo houses
from hostile_helpers import dataforge, refused

TINY = {"inputs.synthetic.episodes": 1, "camera.width": 32, "camera.height": 32, "panorama.face_size": 32,
        "history.frames": 2}


@pytest.mark.parametrize("uri", ["s3://", "s3:///prefix", "gs://"])
def test_an_object_store_uri_without_a_bucket_is_a_recipe_error(tmp_path, uri):
    recipe = small_recipe(tmp_path, {**TINY, "output.dir": uri})
    refused(dataforge("build", recipe, cwd=tmp_path), f"{recipe}: output.dir: {uri!r} names no bucket")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recipe.yaml"]  # no folder "s3:"
    refused(dataforge("build", small_recipe(tmp_path, TINY), "--out", uri, cwd=tmp_path), "names no bucket")


@pytest.mark.parametrize("location", ["s3:/bucket/x", "s3:bucket"])
def test_an_object_store_uri_missing_a_slash_is_a_recipe_error(tmp_path, capsys, location):
    recipe = small_recipe(tmp_path, TINY)
    code, err, _ = run_cli(capsys, "build", recipe, "--out", location)
    refused((code, err, ""), f"{recipe}: output.dir: {location!r} looks like an object store URI missing a slash")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recipe.yaml"]


@pytest.mark.parametrize("command", ["validate", "inspect", "preview"])
def test_readers_refuse_an_object_store_uri_without_a_bucket(tmp_path, command):
    refused(dataforge(command, "s3://", cwd=tmp_path), "s3://: 's3://' names no bucket; expected s3://bucket/prefix")


@pytest.mark.parametrize("endpoint", ["http://127.0.0.1:1", "not a url"])
def test_an_unreachable_object_store_is_one_line(endpoint):
    env = {"AWS_ENDPOINT_URL": endpoint, "AWS_ACCESS_KEY_ID": "x", "AWS_SECRET_ACCESS_KEY": "x",
           "AWS_EC2_METADATA_DISABLED": "true", "AWS_DEFAULT_REGION": "us-east-1"}
    for command in ("validate", "inspect"):
        refused(dataforge(command, "s3://bucket/dataset", env=env), "s3://bucket/dataset: cannot reach the object "
                                                                   "store")


@pytest.fixture
def dataset(eco_cubemap, tmp_path):
    return shutil.copytree(eco_cubemap, tmp_path / "dataset")


@pytest.mark.parametrize("damage, message", [
    (lambda meta: (meta.joinpath("info.json").unlink(), meta.joinpath("info.json").mkdir()),
     "meta/info.json: cannot be read: Is a directory"),
    (lambda meta: meta.joinpath("manifest.json").write_bytes(b"\xff\xfe not text"), "meta/manifest.json: not valid JSON"),
    (lambda meta: meta.joinpath("info.json").write_text("[" * 100_000), "meta/info.json: not valid JSON"),
    (lambda meta: (meta.joinpath("manifest.json").unlink(), meta.joinpath("manifest.json").symlink_to("manifest.json")),
     "meta/manifest.json: cannot be read: Too many levels of symbolic links"),
    (lambda meta: (meta.joinpath("manifest.json").unlink(), meta.joinpath("manifest.json").symlink_to("/etc/hostname")),
     "meta/manifest.json: leads outside the dataset folder"),
], ids=["info a folder", "manifest not UTF-8", "info nested too deeply", "manifest a symlink loop",
        "manifest a symlink out"])
def test_hostile_metadata_files_are_one_line(dataset, tmp_path, capsys, damage, message):
    damage(dataset / "meta")
    refused(dataforge("inspect", dataset), f"{dataset}/{message}")
    code, err, _ = run_cli(capsys, "export", dataset, "--to", "navila", tmp_path / "out")
    refused((code, err, ""), f"{dataset}/{message}")


def test_unusable_output_paths_are_one_line(eco_cubemap, tmp_path):
    (tmp_path / "a_file").write_text("x")
    refused(dataforge("export", eco_cubemap, "--to", "navila", tmp_path / "a_file" / "out"),
            f"{tmp_path}/a_file/out: OUT: cannot create the folder: Not a directory")
    refused(dataforge("preview", eco_cubemap, "-o", tmp_path),
            f"{tmp_path}: --output: cannot write the PNG: Is a directory")
    refused(dataforge("build", small_recipe(tmp_path, TINY), "--out", tmp_path / "a_file" / "out"),
            f"{tmp_path}/a_file/out: output.dir: cannot create the folder: Not a directory")


def test_an_unusable_cache_folder_is_one_line(tmp_path):
    (tmp_path / "a_file").write_text("x")
    refused(dataforge("build", small_recipe(tmp_path, TINY), env={"DATAFORGE_CACHE": str(tmp_path / "a_file")}),
            f"{tmp_path}/a_file/synthetic: DATAFORGE_CACHE: cannot write the demo houses there: Not a directory")
    assert not (tmp_path / "out").exists()
