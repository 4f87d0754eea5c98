"""Datasets on object storage: ``output.dir: s3://bucket/prefix`` against a local S3 server (moto's server
mode on 127.0.0.1), from the CLI and the library: the same bytes as a local build, validate, inspect, resume
and ``datasets.load_dataset``."""
import importlib.util
import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

import dataforge
from dataforge.builder import build
from dataforge.description import DatasetDescription
from dataforge.errors import InputError
from dataforge.inspect_dataset import inspect_dataset
from dataforge.preview import preview
from dataforge.storage import open_storage
from dataforge.validate import validate

DEMO_RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml"
_BUCKETS = itertools.count()
needs_moto = pytest.mark.skipif(importlib.util.find_spec("moto") is None, reason="moto[server] is not installed")


@pytest.fixture(scope="module")
def s3_server():
    """A moto S3 server on a free port of 127.0.0.1: its endpoint URL."""
    from moto.server import ThreadedMotoServer

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    yield f"http://{host}:{port}"
    server.stop()


@pytest.fixture
def s3(s3_server, monkeypatch):
    """The standard AWS variables pointing at ``s3_server`` (for this process and its subprocesses), and a
    new bucket: its name."""
    import pyarrow.fs as pafs

    for name, value in {"AWS_ENDPOINT_URL": s3_server, "AWS_ACCESS_KEY_ID": "testing",
                        "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}.items():
        monkeypatch.setenv(name, value)
    bucket = f"datasets-{next(_BUCKETS)}"
    pafs.S3FileSystem(endpoint_override=s3_server, allow_bucket_creation=True).create_dir(bucket)
    return bucket


def _cli(*args) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.run([sys.executable, "-m", "dataforge.cli", "-q", *args], env=env, capture_output=True,
                          text=True, timeout=600)


@needs_moto
@pytest.mark.slow
def test_a_build_into_s3_is_the_local_build_and_validates_resumes_and_loads(s3, eco_tiny_recipe, tmp_path,
                                                                            monkeypatch):
    recipe = eco_tiny_recipe(3)
    local = build(recipe, out=tmp_path / "local", progress=False)
    uri = f"s3://{s3}/vln/r2r"

    built = _cli("build", str(recipe), "--out", uri)
    assert built.returncode == 0, built.stderr
    assert f"content hash {local.content_hash}" in built.stdout

    store = open_storage(uri)
    local_files = sorted(p.relative_to(local.out_dir).as_posix() for p in local.out_dir.rglob("*") if p.is_file())
    assert store.list_files() == local_files   # no staging or temporary file in the store
    for name in local_files:
        if name != "meta/info.json":   # its recipe names the output folder
            assert store.read_bytes(name) == (local.out_dir / name).read_bytes(), name

    checked = _cli("validate", uri)
    assert checked.returncode == 0 and checked.stdout.strip() == f"{uri}: ok", checked.stdout + checked.stderr
    assert inspect_dataset(uri)["counts"] == inspect_dataset(local.out_dir)["counts"]
    assert preview(uri, tmp_path / "sheet.png").stat().st_size > 0
    assert DatasetDescription.read(uri).tables == DatasetDescription.read(local.out_dir).tables
    rows, local_rows = dataforge.open(uri), dataforge.open(local.out_dir)
    assert len(rows) == len(local_rows) and rows[len(rows) // 2] == local_rows[len(rows) // 2]
    assert rows.lookup(local_rows[0]["sample_id"]) == local_rows[0]

    # a shard whose record is gone (the build died before writing it) is redone; the others are kept
    store.remove("meta/shards/shard-00001.json")
    store.remove("meta/manifest.json")
    resumed = _cli("build", str(recipe), "--out", uri)
    assert resumed.returncode == 0, resumed.stderr
    assert f"({local.shards - 1} already done)" in resumed.stdout
    assert f"content hash {local.content_hash}" in resumed.stdout
    assert validate(uri, progress=False) == []

    corrupt = store.read_bytes("data/steps/shard-00000.parquet")[:-10]
    with store.fs.open_output_stream(store.key("data/steps/shard-00000.parquet")) as f:
        f.write(corrupt)
    size, unreadable = validate(uri, progress=False)
    assert size == f"data/steps/shard-00000.parquet: {len(corrupt)} bytes, the manifest says {len(corrupt) + 10}"
    assert unreadable.startswith("data/steps/shard-00000.parquet: unreadable Parquet")

    datasets = pytest.importorskip("datasets")
    pytest.importorskip("s3fs")
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "hf"))
    steps = datasets.load_dataset("parquet", data_files=f"{uri}/data/steps/shard-0000[12].parquet", split="train")
    reference = datasets.load_dataset("parquet", data_files=[str(local.out_dir / f"data/steps/shard-0000{i}.parquet")
                                                            for i in (1, 2)], split="train")
    assert steps.num_rows == reference.num_rows and steps[0]["sample_id"] == reference[0]["sample_id"]


@needs_moto
@pytest.mark.slow
def test_a_missing_bucket_or_a_folder_of_other_files_is_one_line_and_exit_2(s3, eco_tiny_recipe):
    recipe = eco_tiny_recipe(3)
    missing = _cli("build", str(recipe), "--out", "s3://no-such-bucket/x", "--limit", "1")
    assert missing.returncode == 2 and missing.stderr.count("\n") == 1, missing.stderr
    assert "s3://no-such-bucket/x: output.dir: bucket 'no-such-bucket' does not exist" in missing.stderr

    store = open_storage(f"s3://{s3}/taken")
    store.write_text_atomic("notes.txt", "not a dataset")
    with pytest.raises(InputError, match="exists, is not empty and holds no dataforge build"):
        build(recipe, out=f"s3://{s3}/taken", limit=1, progress=False)
    assert store.list_files() == ["notes.txt"]


def test_credentials_in_a_recipe_are_refused_it_is_copied_into_the_dataset():
    with pytest.raises(InputError, match=r"output.storage_options.secret_key: credentials belong in the environment"):
        open_storage("s3://bucket/x", {"secret_key": "abc", "region": "eu-west-1"})


def test_a_key_that_climbs_out_of_the_prefix_is_not_inside_it():
    store = open_storage("s3://bucket/datasets/r2r")
    assert store.inside("data/steps/shard-00000.parquet") and store.inside("data/../meta/manifest.json")
    assert not any(store.inside(key) for key in ("../other/data.parquet", "data/../../x", "/etc/hostname"))
    with pytest.raises(InputError, match=r"s3://bucket/datasets/r2r/../x: output.dir: is outside the dataset prefix"):
        store.check_inside("../x")


def test_a_uri_stays_a_uri_and_a_path_is_resolved_against_the_recipe(tmp_path):
    from dataforge.recipe import load_recipe

    recipe = load_recipe(DEMO_RECIPE)
    assert recipe.with_overrides(out="s3://bucket/prefix/").output.dir == "s3://bucket/prefix"
    assert recipe.output.dir == (DEMO_RECIPE.parent.parent / "build" / "demo").resolve()
    assert open_storage(recipe.output.dir).is_local and not open_storage("s3://bucket/prefix").is_local


def test_an_ablation_into_object_storage_is_refused_its_report_is_a_local_folder():
    from dataforge.ablate import load_ablation

    spec = DEMO_RECIPE.parent / "ablations" / "method.yaml"
    with pytest.raises(InputError, match=r"method.yaml: --out: an ablation writes a local folder, not s3://b/x"):
        load_ablation(spec, out="s3://b/x")
