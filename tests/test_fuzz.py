"""Fuzzing, bounded in time: generated hostile glTF files (structure, references, counts, extensions) and mutated
dataset folders (metadata, manifests, shards). Every run ends in a clean refusal (an InputError, one line naming
the file) or a result; nothing outside the folders named is opened (a sentinel beside them, /dev/zero and
/etc/hostname are watched through an audit hook on "open"); Python's allocations stay small (tracemalloc, numpy's
arrays included); no run blocks (an alarm would fail it)."""
import copy
import json
import os
import shutil
import signal
import sys
import tempfile
import tracemalloc
from contextlib import contextmanager
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings, strategies as st

import dataforge
from dataforge.errors import InputError
from dataforge.scenes import load_scene
from hostile_helpers import data_uri, glb_bytes, quad_gltf

PEAK_BYTES = 64 << 20  # of one run's Python allocations; a hostile count once asked for terabytes
RUN_S = 20  # one run's wall-clock bound (only a blocked read gets near it)
# runs per test; DATAFORGE_FUZZ_EXAMPLES=5000 fuzzes longer (by hand, not in CI)
FUZZ = settings(max_examples=int(os.environ.get("DATAFORGE_FUZZ_EXAMPLES", 60)), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                         HealthCheck.too_slow])

_OPENED: list[str] | None = None  # paths opened while a run is watched


def _audit(event, args):
    if event == "open" and _OPENED is not None and isinstance(args[0], (str, bytes, os.PathLike)):
        _OPENED.append(os.fsdecode(args[0]))


sys.addaudithook(_audit)  # audit hooks cannot be removed: it records only inside ``watched``


@contextmanager
def watched(forbidden: list[Path]):
    """Run the block with every open recorded, an alarm and tracemalloc; then assert that none of the
    ``forbidden`` files (or anything under a forbidden folder) was opened and the peak stayed small."""
    global _OPENED
    _OPENED = []

    def blocked(signum, frame):
        raise TimeoutError(f"a run took over {RUN_S} s (a blocking read?)")

    previous = signal.signal(signal.SIGALRM, blocked)
    signal.alarm(RUN_S)
    tracemalloc.start()
    try:
        yield
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        opened, _OPENED = _OPENED, None
    targets = [os.path.realpath(f) for f in forbidden]
    for path in opened:
        real = os.path.realpath(path)
        assert not any(real == t or real.startswith(t + os.sep) for t in targets), f"opened {path}"
    assert peak < PEAK_BYTES, f"{peak} bytes allocated"


def clean_refusal(err: InputError, file) -> None:
    assert "\n" not in str(err) and str(err).startswith(str(file)), str(err)


# ------------------------------------------------------------------ glTF

@pytest.fixture(scope="module")
def scene_folder():
    """tmp/scene (a buffer file, a fifo, a folder, a symlink out) and tmp/outside/secret.bin beside it."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "outside").mkdir()
        (root / "outside" / "secret.bin").write_bytes(quad_gltf()[1])
        scene = root / "scene"
        (scene / "folder").mkdir(parents=True)
        (scene / "buffer.bin").write_bytes(quad_gltf()[1])
        os.mkfifo(scene / "fifo")
        (scene / "link_out").symlink_to(root / "outside" / "secret.bin")
        yield scene, [root / "outside", Path("/dev/zero"), Path("/etc/hostname")]


URIS = st.sampled_from(["buffer.bin", "../outside/secret.bin", "{outside}/secret.bin", "/dev/zero", "/etc/hostname",
                        "fifo", "folder", "link_out", "missing.bin", "", "%2e%2e/outside/secret.bin",
                        "folder/../../outside/secret.bin", "data:,abc", "data:;base64,!!!!", data_uri(b"\0" * 64),
                        "file:///etc/hostname", "C:\\secret.bin"])
COUNTS = st.one_of(st.integers(-3, 70), st.sampled_from([2 ** 31, 2 ** 32 + 1, 10 ** 12, 2 ** 63 - 1]))
JSON = st.recursive(st.none() | st.booleans() | COUNTS | st.floats() | st.text(max_size=6) | URIS,
                    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
                    max_leaves=8)
EXTENSIONS = st.sampled_from(["KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_texture_basisu",
                              "KHR_mesh_quantization", "EXT_unknown", "KHR_texture_transform"])


def _paths(value, prefix=()):
    """Every key path into a JSON value."""
    yield prefix
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        yield from _paths(item, (*prefix, key))


def _set(document, path, value):
    target = document
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value


@st.composite
def hostile_gltf(draw):
    """(document, binary or None, suffix): the quad with a few mutations of its structure, references, counts
    and extensions."""
    document, binary = copy.deepcopy(quad_gltf())
    kinds = draw(st.lists(st.sampled_from(["value", "uri", "count", "nodes", "extension", "meshopt", "draco",
                                            "image"]), min_size=1, max_size=4))
    for kind in sorted(kinds, key=lambda k: k == "value"):  # the structure first, then any value anywhere
        if kind == "value":
            paths = [p for p in _paths(document) if p]
            _set(document, draw(st.sampled_from(paths)), draw(JSON))
        elif kind == "uri":
            document["buffers"] = [{"byteLength": draw(COUNTS), "uri": draw(URIS)}]
        elif kind == "count":
            accessor = draw(st.sampled_from(["count", "byteOffset", "componentType", "bufferView"]))
            document["accessors"][draw(st.integers(0, 1))][accessor] = draw(COUNTS)
        elif kind == "nodes":
            size = draw(st.integers(1, 5))
            document["nodes"] = [{"mesh": 0, "children": draw(st.lists(st.integers(-1, size), max_size=3))}
                                 for _ in range(size)]
            document["scenes"] = [{"nodes": draw(st.lists(st.integers(0, size), max_size=3))}]
        elif kind == "extension":
            document["extensionsRequired"] = draw(st.lists(EXTENSIONS, max_size=2))
        elif kind == "meshopt":
            document["bufferViews"][0]["extensions"] = {"EXT_meshopt_compression": {
                "buffer": 0, "byteLength": draw(COUNTS), "count": draw(COUNTS), "byteStride": draw(COUNTS),
                "mode": draw(st.sampled_from(["ATTRIBUTES", "TRIANGLES", "INDICES", "X"]))}}
        elif kind == "draco":
            document["meshes"][0]["primitives"][0]["extensions"] = {"KHR_draco_mesh_compression": {
                "bufferView": draw(st.integers(0, 2)), "attributes": {"POSITION": draw(st.integers(0, 2))}}}
        else:
            document["meshes"][0]["primitives"][0]["material"] = 0
            document.update(materials=[{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
                            textures=[{"source": 0}], images=[{"uri": draw(URIS)}])
    if draw(st.booleans()):
        return document, None, ".gltf"
    return document, binary, ".glb"


@FUZZ
@given(case=hostile_gltf())
def test_hostile_gltf_files_are_refused_cleanly_or_loaded(scene_folder, case):
    folder, forbidden = scene_folder
    document, binary, suffix = case
    text = json.dumps(document).replace("{outside}", str(folder.parent / "outside"))
    path = folder / f"house{suffix}"
    path.write_bytes(glb_bytes(json.loads(text), binary) if suffix == ".glb" else text.encode())
    with watched(forbidden):
        try:
            scene = load_scene(path)
        except InputError as err:
            clean_refusal(err, path)
            event(f"refused: {err.field.split('[')[0]}")  # --hypothesis-show-statistics lists how runs ended
            return
    event("loaded")
    assert scene.triangle_count > 0


# ------------------------------------------------------------------ dataset folders

def _mutate_json(draw, path: Path) -> None:
    data = json.loads(path.read_text())
    paths = [p for p in _paths(data) if p]
    named = [p for p in paths if p[-1] in ("path", "bytes", "rows", "files", "shards", "tables", "split_files")]
    if named and draw(st.booleans()):  # half the runs edit what names and sizes the files
        paths = named
    _set(data, draw(st.sampled_from(paths)), draw(st.one_of(JSON, st.sampled_from([
        "../victim/shard-00000.parquet", "../victim/*.parquet", "/etc/hostname", "data/steps/*.parquet"]))))
    path.write_text(json.dumps(data))


def _mutate_shard(draw, dataset: Path, victim: Path) -> None:
    shards = sorted(p for p in dataset.glob("data/*/*.parquet") if p.is_file() and not p.is_symlink()
                    and p.stat().st_size)
    if not shards:
        return
    shard = shards[draw(st.integers(0, len(shards) - 1))]
    how = draw(st.sampled_from(["truncate", "flip", "delete", "folder", "link out", "empty"]))
    data = shard.read_bytes()
    if how == "truncate":
        shard.write_bytes(data[:draw(st.integers(0, len(data) - 1))])
    elif how == "flip":
        at = draw(st.integers(0, len(data) - 1))
        shard.write_bytes(data[:at] + bytes([data[at] ^ draw(st.integers(1, 255))]) + data[at + 1:])
    elif how == "empty":
        shard.write_bytes(b"")
    else:
        shard.unlink()
        if how == "folder":
            shard.mkdir()
        elif how == "link out":
            shard.symlink_to(victim / "shard-00000.parquet")


@FUZZ
@given(data=st.data())
def test_mutated_dataset_folders_are_refused_cleanly_or_read_whole(eco_cubemap, data):
    expected_rows = json.loads((eco_cubemap / "meta" / "manifest.json").read_text())["counts"]["steps"]
    with tempfile.TemporaryDirectory() as tmp:
        dataset = shutil.copytree(eco_cubemap, Path(tmp) / "dataset")
        victim = shutil.copytree(eco_cubemap / "data" / "steps", Path(tmp) / "victim")
        for _ in range(data.draw(st.integers(1, 2))):
            where = data.draw(st.sampled_from(["info", "manifest", "shard"]))
            if where == "shard":
                _mutate_shard(data.draw, dataset, victim)
            else:
                _mutate_json(data.draw, dataset / "meta" / f"{where}.json")
        reader = data.draw(st.sampled_from(["open", "inspect", "export", "validate"]))
        with watched([victim, Path("/etc/hostname")]):
            try:
                if reader == "open":
                    rows = dataforge.open(dataset)
                    got = [len(rows), rows[0]["sample_id"], rows[-1]["sample_id"]]
                elif reader == "inspect":
                    from dataforge.inspect_dataset import inspect_dataset
                    got = [inspect_dataset(dataset)["tables"]["steps"]["rows"]]
                elif reader == "validate":  # lists the problems it finds, one line each
                    from dataforge.validate import validate
                    problems = validate(dataset, decode_images=False, progress=False)
                    assert all(isinstance(p, str) and "\n" not in p for p in problems)
                    got = [expected_rows]
                else:
                    from dataforge.exports import export
                    export(dataset, "navila", Path(tmp) / "exported", progress=False)
                    got = [expected_rows]
            except InputError as err:
                assert "\n" not in str(err) and str(dataset) in str(err), str(err)
                event(f"refused: {err.field.split('[')[0] or err.message[:30]}")
                return
        event(f"read: {reader}")
        assert got[0] == expected_rows  # read whole: a mutation the checks let through changed no row count
