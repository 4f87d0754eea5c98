"""``dataforge validate DIR``: exit 0 for a sound dataset, else exit 1 with one line per problem naming it."""
import json
import shutil

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dataforge.builder import build
from dataforge.metadata import dataset_hash
from dataforge.shards import file_sha256
from build_helpers import demo_cache, run_cli, small_recipe  # noqa: F401 - demo_cache is an autouse fixture


@pytest.fixture(scope="module")
def built(tmp_path_factory, eco_cache):
    """A small demo dataset of 2 episodes in 2 shards, built once."""
    folder = tmp_path_factory.mktemp("validate")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DATAFORGE_CACHE", str(eco_cache))
        summary = build(small_recipe(folder, {"inputs.limit": 2}), progress=False)
    assert summary.shards == 2
    return summary.out_dir


@pytest.fixture
def dataset(built, tmp_path):
    """A copy of ``built`` to damage."""
    return shutil.copytree(built, tmp_path / "dataset")


def validate_cli(capsys, folder) -> tuple[int, list[str]]:
    """Exit code and stdout lines of ``dataforge -q validate folder``."""
    code, _, out = run_cli(capsys, "-q", "validate", folder)
    return code, out.splitlines()


def rewrite_shard(dataset, relative: str, table) -> None:
    """Replace a shard file by ``table`` and make the manifest agree, as a buggy writer would have."""
    pq.write_table(table, dataset / relative)
    manifest = json.loads((dataset / "meta" / "manifest.json").read_text())
    for shard in manifest["shards"]:
        for record in shard["files"].values():
            if record["path"] == relative:
                record.update(rows=table.num_rows, bytes=(dataset / relative).stat().st_size,
                              sha256=file_sha256(dataset / relative))
    manifest["content_hash"] = dataset_hash(manifest["shards"])
    manifest["counts"]["steps"] = sum(s["files"]["steps"]["rows"] for s in manifest["shards"])
    info = json.loads((dataset / "meta" / "info.json").read_text())
    info.update(content_hash=manifest["content_hash"], counts=manifest["counts"])
    for name, content in (("manifest.json", manifest), ("info.json", info)):
        (dataset / "meta" / name).write_text(json.dumps(content))


def test_a_sound_dataset_passes(built, capsys):
    assert validate_cli(capsys, built) == (0, [f"{built}: ok"])


def test_a_corrupted_shard_is_named(dataset, capsys):
    shard = dataset / "data" / "steps" / "shard-00001.parquet"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2: len(data) // 2 + 8] = bytes(b ^ 0xFF for b in data[len(data) // 2: len(data) // 2 + 8])
    shard.write_bytes(bytes(data))
    code, lines = validate_cli(capsys, dataset)
    assert code == 1
    assert "data/steps/shard-00001.parquet: sha256 differs from the manifest (the file changed after the build)" \
        in lines
    assert all(line.startswith("data/steps/shard-00001.parquet: ") for line in lines)


def test_a_deleted_shard_is_named(dataset, capsys):
    (dataset / "data" / "reasoning" / "shard-00000.parquet").unlink()
    assert validate_cli(capsys, dataset) == (1, ["data/reasoning/shard-00000.parquet: missing"])


def test_a_missing_manifest_is_named(dataset, capsys):
    (dataset / "meta" / "manifest.json").unlink()
    assert validate_cli(capsys, dataset) == (1, ["meta/manifest.json: missing"])


def test_stray_files_are_named(dataset, capsys):
    (dataset / "data" / "steps" / "shard-00007.parquet").write_bytes(b"PAR1")
    (dataset / "data" / "steps" / ".shard-00001.parquet.tmp").write_bytes(b"PAR1")
    assert validate_cli(capsys, dataset) == (1, [
        "data/steps/.shard-00001.parquet.tmp: not listed in the manifest (left by an interrupted build?)",
        "data/steps/shard-00007.parquet: not listed in the manifest (left by an interrupted build?)"])


def test_a_temporary_file_outside_data_is_named(dataset, capsys):
    (dataset / "meta" / ".info.json.4242-0badcafe.tmp").write_text('{"half": ')  # a build stopped by a full disk
    assert validate_cli(capsys, dataset) == (1, [
        "meta/.info.json.4242-0badcafe.tmp: a temporary file left by an interrupted build (a rerun of the build "
        "removes it)"])


def test_a_manifest_path_outside_the_dataset_is_named_and_not_read(dataset, tmp_path, capsys):
    relative = "data/reasoning/shard-00000.parquet"
    shutil.copy(dataset / relative, tmp_path / "outside.parquet")  # a sound file: only where it lies is wrong
    manifest_file = dataset / "meta" / "manifest.json"
    manifest_file.write_text(manifest_file.read_text().replace(f'"{relative}"', '"../outside.parquet"'))
    assert validate_cli(capsys, dataset) == (1, [
        "../outside.parquet: outside the dataset folder (the manifest is untrusted); not read",
        f"{relative}: not listed in the manifest (left by an interrupted build?)"])


def test_a_truncated_episode_is_named_even_when_the_manifest_agrees_with_the_file(dataset, capsys):
    relative = "data/steps/shard-00000.parquet"
    table = pq.read_table(dataset / relative)
    episode, steps = table.column("episode_id")[0].as_py(), table.column("num_steps")[0].as_py()
    rewrite_shard(dataset, relative, table.slice(0, steps - 2))
    assert validate_cli(capsys, dataset) == (1, [
        f"{relative}: episode {episode}: {steps - 2} rows for {steps} steps, missing steps {steps - 2}, {steps - 1}"])


def test_an_image_that_does_not_decode_is_named(dataset, capsys):
    relative = "data/steps/shard-00001.parquet"
    rows = pq.read_table(dataset / relative).to_pylist()
    rows[3]["rgb"] = {"bytes": b"\xff\xd8 not a jpeg", "path": None}
    rewrite_shard(dataset, relative, pa.Table.from_pylist(rows, schema=pq.read_schema(dataset / relative)))
    assert validate_cli(capsys, dataset) == (1, [f"{relative}: row 3: rgb: image does not decode"])
    assert run_cli(capsys, "-q", "validate", dataset, "--no-images")[0] == 0  # checks all but decoding


def test_a_panorama_short_of_a_face_is_named(dataset, capsys):
    relative = "data/steps/shard-00000.parquet"
    rows = pq.read_table(dataset / relative).to_pylist()
    rows[2]["next_pano_rgb"] = rows[2]["next_pano_rgb"][:3]
    rewrite_shard(dataset, relative, pa.Table.from_pylist(rows, schema=pq.read_schema(dataset / relative)))
    assert validate_cli(capsys, dataset) == (1, [f"{relative}: row 2: next_pano_rgb: 3 images for 4 panorama faces"])


def test_a_malformed_info_json_is_named_with_its_key(dataset, capsys):
    info = json.loads((dataset / "meta" / "info.json").read_text())
    info["counts"]["steps"] = "many"
    (dataset / "meta" / "info.json").write_text(json.dumps(info))
    assert validate_cli(capsys, dataset) == (1, ["meta/info.json: counts.steps: expected an integer, got a string"])


def test_a_folder_that_does_not_exist_is_bad_input(tmp_path, capsys):
    code, err, _ = run_cli(capsys, "validate", tmp_path / "nowhere")
    assert code == 2 and err == [f"dataforge: error: {tmp_path / 'nowhere'}: no such folder"]


def test_other_layouts_pass_too(eco_equirect, capsys):
    """Equirect panoramas and history stored as step references (no history images)."""
    assert validate_cli(capsys, eco_equirect) == (0, [f"{eco_equirect}: ok"])
