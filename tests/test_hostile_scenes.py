"""A scene file is untrusted input: what a glTF file points to must lie inside its folder and be a regular file
of a checked size, its node graph a forest, its accessors inside their buffer views; each refusal is one line
naming the file and the JSON field, exit 2, nothing left on disk. Before, ``buffers[0].uri:
../../../outside/secret.bin`` was read and rendered, ``/dev/zero`` read until memory ran out, and a node that
is its own descendant looped forever."""
import copy
import json
import os

import numpy as np
import pytest

from build_helpers import demo_cache, r2r_recipe, run_cli, run_cli_measured  # noqa: F401 - demo_cache: autouse
from hostile_helpers import data_uri, glb_bytes, quad_gltf, refused

PEAK_RSS_MIB = 1000  # the refused build's whole process, open3d and pyarrow imported: ~300 MiB


@pytest.fixture
def scene_build(tmp_path, scene_demo):
    """``make(document, binary=None, files={}) -> recipe``: the demo episodes (one) with their scene file
    demo/house_0/house_0.glb replaced by the glb of ``document`` and ``binary``, ``files`` ({name: bytes})
    beside it; tmp_path/outside/secret.bin lies outside the scenes root."""
    _, episodes_dir = scene_demo
    folder = tmp_path / "scenes" / "demo" / "house_0"
    folder.mkdir(parents=True)
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "secret.bin").write_bytes(quad_gltf()[1])

    def make(document, binary=None, files=None):
        (folder / "house_0.glb").write_bytes(glb_bytes(document, binary))
        for name, data in (files or {}).items():
            (folder / name).write_bytes(data)
        return r2r_recipe(tmp_path, episodes_dir, tmp_path / "scenes", {"inputs.limit": 1})

    make.folder, make.scene = folder, folder / "house_0.glb"
    return make


def external(uri: str) -> dict:
    """The quad with its buffer in the file ``uri`` instead of the glb's BIN chunk."""
    document = copy.deepcopy(quad_gltf()[0])
    document["buffers"][0]["uri"] = uri
    return document


def edited(edit) -> tuple[dict, bytes]:
    document, binary = quad_gltf()
    document = copy.deepcopy(document)
    edit(document)
    return document, binary


def textured(uri: str) -> dict:
    """The quad (its buffer embedded as a data: URI) with a base colour texture read from ``uri``."""
    document, binary = copy.deepcopy(quad_gltf())
    document["buffers"][0]["uri"] = data_uri(binary)
    document["meshes"][0]["primitives"][0]["material"] = 0
    document.update(materials=[{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
                    textures=[{"source": 0}], images=[{"uri": uri}])
    return document


def build_refused(capsys, recipe, *expected) -> str:
    code, err, _ = run_cli(capsys, "-q", "build", recipe)
    line = refused((code, err, ""), *expected)
    assert not (recipe.parent / "out").exists()
    return line


@pytest.mark.parametrize("uri", ["../../../outside/secret.bin", "{tmp}/outside/secret.bin", "/etc/hostname",
                                 "sub/../../../../outside/secret.bin", "%2E%2E/%2E%2E/%2E%2E/outside/secret.bin"])
def test_a_buffer_outside_the_scene_folder_is_refused_unread(scene_build, capsys, tmp_path, uri):
    uri = uri.format(tmp=tmp_path)
    line = build_refused(capsys, scene_build(external(uri)), f"{scene_build.scene}: buffers[0].uri: ",
                         "leads outside the scene file's folder")
    assert "bytes" not in line  # nothing about the file outside (its size) shows


def test_images_outside_the_scene_folder_are_refused(scene_build, capsys):
    build_refused(capsys, scene_build(textured("../../../outside/secret.png")),
                  f"{scene_build.scene}: images[0].uri: '../../../outside/secret.png' leads outside")


def test_a_symlink_out_of_the_scene_folder_is_refused(scene_build, capsys, tmp_path):
    (scene_build.folder / "buffer.bin").symlink_to(tmp_path / "outside" / "secret.bin")
    build_refused(capsys, scene_build(external("buffer.bin")), "buffers[0].uri: 'buffer.bin' leads outside")


@pytest.mark.parametrize("document, field", [(external("a\0b.bin"), "buffers[0].uri"),
                                             (textured("x%00.png"), "images[0].uri")], ids=["buffer", "image"])
def test_a_uri_holding_a_nul_is_refused(scene_build, capsys, document, field):
    build_refused(capsys, scene_build(document), f"{field}: ", "holds a NUL character")  # was ValueError, exit 1


def test_dev_zero_is_refused_with_little_memory(scene_build):
    code, stderr, peak_rss_mib = run_cli_measured("-q", "build", scene_build(external("/dev/zero")))
    refused((code, stderr.splitlines(), ""), "buffers[0].uri: '/dev/zero' leads outside")
    assert peak_rss_mib < PEAK_RSS_MIB


def test_a_glb_json_chunk_longer_than_the_file_is_refused_unallocated(scene_build, capsys):
    import struct
    import tracemalloc

    recipe = scene_build(*quad_gltf())
    glb = bytearray(scene_build.scene.read_bytes())
    struct.pack_into("<I", glb, 12, 0xFFFFFFF0)  # the JSON chunk's length: 4 GiB in a file of a few hundred bytes
    scene_build.scene.write_bytes(glb)
    tracemalloc.start()
    try:
        build_refused(capsys, recipe, f"{scene_build.scene}: mesh: ", "cut short")
        peak_mib = tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()
    assert peak_mib < 512  # was a 4 GiB read() buffer (the scene cache's key read the chunk's declared length)


@pytest.mark.parametrize("kind", ["fifo", "folder"])
def test_a_reference_that_is_not_a_regular_file_is_refused_unopened(scene_build, capsys, kind):
    target = scene_build.folder / "buffer.bin"
    os.mkfifo(target) if kind == "fifo" else target.mkdir()  # opening the fifo would block the build
    build_refused(capsys, scene_build(external("buffer.bin")), "buffers[0].uri: 'buffer.bin' is not a regular file")


def test_a_buffer_file_shorter_than_its_byte_length_is_refused(scene_build, capsys):
    recipe = scene_build(external("buffer.bin"), files={"buffer.bin": quad_gltf()[1][:20]})
    build_refused(capsys, recipe, "buffers[0].uri: holds 20 bytes, fewer than the byteLength 60")


def test_a_data_uri_over_the_cap_is_refused(scene_build, capsys, monkeypatch):
    monkeypatch.setattr("dataforge.gltf.MAX_FILE_BYTES", 40)  # the real cap is 2 GiB
    build_refused(capsys, scene_build(external(data_uri(quad_gltf()[1]))),
                  "buffers[0].uri: a data: URI of over 40 bytes (MAX_FILE_BYTES)")


@pytest.mark.parametrize("nodes, roots, message", [
    ([{"mesh": 0, "children": [0]}], [0], "nodes[0].children: node 0 is its own descendant"),
    ([{"mesh": 0, "children": [1]}, {"children": [2]}, {"children": [0]}], [0],
     "nodes[2].children: node 0 is its own descendant"),
    ([{"mesh": 0, "children": [2]}, {"children": [2]}, {}], [0, 1], "nodes[1].children: node 2 has two parents"),
    ([{"mesh": 0, "children": [7]}], [0], "nodes[0].children: 7 is not a node index"),
    ([{"mesh": 0, "children": [1]}] + [{"children": [i + 2]} for i in range(299)] + [{}], [0],
     "nodes: nested deeper than 256 levels (MAX_NODE_DEPTH)"),
], ids=["itself", "a loop of three", "two parents", "no such node", "too deep"])
def test_a_node_graph_that_is_not_a_forest_is_refused(scene_build, capsys, nodes, roots, message):
    def graph(document):
        document["nodes"], document["scenes"] = nodes, [{"nodes": roots}]

    build_refused(capsys, scene_build(*edited(graph)), f"{scene_build.scene}: {message}")


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["accessors"][0].update(count=10 ** 12),
     "accessors[0]: 1000000000000 elements reach past the end of its buffer view (48 bytes)"),
    (lambda d: (d["accessors"][0].pop("bufferView"), d["accessors"][0].update(count=10 ** 12)),
     "accessors[0].count: 1000000000000 elements without a buffer view"),
    (lambda d: d["accessors"][0].update(count=-1), "accessors[0].count: expected a whole number >= 0, got -1"),
    (lambda d: d["accessors"][0].update(componentType=5127), "accessors[0].componentType: 5127 is not one of"),
    (lambda d: d["accessors"][0].update(type="MAT9"), "accessors[0].type: 'MAT9' is not one of"),
    (lambda d: d["bufferViews"][0].update(byteStride=-12), "bufferViews[0].byteStride: -12 for elements of 12 bytes"),
    (lambda d: d["bufferViews"][0].update(byteOffset=-8), "bufferViews[0].byteOffset: expected a whole number >= 0"),
    (lambda d: d["meshes"][0]["primitives"][0].update(indices=5), "accessors: no item 5 (the file has 2)"),
], ids=["count past its view", "count without a view", "negative count", "component type", "type", "stride",
        "negative offset", "no such accessor"])
def test_an_accessor_inconsistent_with_its_buffer_view_is_refused_before_allocating(scene_build, capsys, edit,
                                                                                     message):
    build_refused(capsys, scene_build(*edited(edit)), f"{scene_build.scene}: {message}")


def test_json_nested_too_deeply_is_refused(scene_build, capsys):
    document = quad_gltf()[0] | {"extras": json.loads("[" * 500 + "]" * 500)}
    text = json.dumps(document).replace('"extras": ' + "[" * 500, '"extras": ' + "[" * 100_000)
    text = text.replace("]" * 500, "]" * 100_000)
    scene_build.scene.parent.mkdir(parents=True, exist_ok=True)
    recipe = scene_build(quad_gltf()[0])
    scene_build.scene.write_bytes(text.encode())  # a .glb name holding glTF JSON: read as JSON
    build_refused(capsys, recipe, f"{scene_build.scene}: mesh: cannot read the mesh: its JSON is nested too deeply")


def test_a_reference_inside_the_folder_still_loads(scene_build):
    """The checks refuse only what leads outside: a buffer beside the file and one in a subfolder load."""
    from dataforge.scenes import load_scene

    (scene_build.folder / "buffers").mkdir()
    (scene_build.folder / "buffers" / "quad.bin").write_bytes(quad_gltf()[1])
    scene_build(external("buffers/quad.bin"))
    scene = load_scene(scene_build.scene)
    np.testing.assert_allclose(scene.bounds, [[-1, 0, -1], [1, 0, 1]])


def test_a_texture_declaring_gigapixels_is_refused_before_it_is_decoded(scene_build, capsys):
    """A 9000 x 9000 PNG of one colour is a small file that would decode to 243 MB of RGB."""
    import io

    from PIL import Image

    png = io.BytesIO()
    Image.new("L", (9000, 9000)).save(png, format="PNG")
    document = textured("big.png")
    recipe = scene_build(document, files={"big.png": png.getvalue()})
    build_refused(capsys, recipe, f"{scene_build.scene}: texture: images[0] (big.png) is 9000 x 9000 pixels, "
                                  "over the 67108864 a texture may have (MAX_TEXTURE_PIXELS)")
