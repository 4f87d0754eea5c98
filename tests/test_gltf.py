"""glTF extensions: a textured room written plainly and with KTX2 textures, Draco or meshopt geometry and a texture
transform (each made here with the real encoder), rendered and compared with the plain room."""
import gzip
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import dataforge

from dataforge.errors import InputError
from dataforge.geometry import Camera, Pose, View
from dataforge.panorama import cubemap_views
from dataforge.recipe import load_recipe
from dataforge.render import create_renderer
from dataforge.scenes import load_scene
from gltf_room import GlbWriter, ktx2_bytes, png_bytes, room_glb, room_texture

pytest.importorskip("DracoPy")
basisu = pytest.importorskip("opengl_basisu")
RECIPES = Path(__file__).resolve().parents[1] / "recipes"
FACES = ("left", "front", "right", "back", "up", "down")
VIEWS = cubemap_views(Pose(np.array([0.4, 0.0, 0.3]), 0.3), 128, 1.25, FACES)


@pytest.fixture(scope="module")
def texture():
    return room_texture()


@pytest.fixture(scope="module")
def ktx2(texture):
    """The texture as KTX2 files, by Basis codec."""
    return {codec: ktx2_bytes(texture, codec) for codec in ("uastc", "etc1s")}


@pytest.fixture(scope="module")
def plain_room(tmp_path_factory, texture):
    """The uncompressed room and its six cubemap faces: (rgb int, depth metres)."""
    return render(write(tmp_path_factory.mktemp("plain") / "room.glb", room_glb(png_bytes(texture))))


def write(path, data: bytes):
    path.write_bytes(data)
    return path


def render(path, **settings):
    with create_renderer("raycast", load_scene(path), **settings) as renderer:
        rgb, depth = renderer.render(VIEWS)
    return rgb.astype(np.int64), depth


def test_meshopt_geometry_renders_exactly_as_the_plain_room(tmp_path, plain_room, texture):
    pytest.importorskip("meshopt")
    path = write(tmp_path / "room.glb", room_glb(png_bytes(texture), geometry="meshopt"))
    assert b'"extensionsRequired": ["EXT_meshopt_compression"]' in path.read_bytes()
    rgb, depth = render(path)
    # meshopt's codec is lossless: the same floats, so the same picture
    assert np.array_equal(depth, plain_room[1]) and np.array_equal(rgb, plain_room[0])


def test_draco_geometry_at_16_bits_keeps_depth_within_a_tenth_of_a_millimetre(tmp_path, plain_room, texture):
    # 16 bits over the room's 6 m: a 0.09 mm grid, so a vertex moves at most 0.05 mm; uv stay floats
    rgb, depth = render(write(tmp_path / "room.glb", room_glb(png_bytes(texture), geometry="draco", draco_bits=16)))
    plain_rgb, plain_depth = plain_room
    assert np.abs(depth - plain_depth).max() < 1e-4
    # colour changes only where a ray moves across a texel's filtering step or, at the room's corners,
    # from one wall onto the next (measured: 0.006 mean, 1.2 % of pixels off by any amount)
    error = np.abs(rgb - plain_rgb).max(axis=-1)
    assert error.mean() < 0.05 and (error > 8).mean() < 5e-4


def test_draco_at_11_bits_is_lossy_and_the_error_is_the_quantisation_step(tmp_path, plain_room, texture):
    # 11 bits over 6 m: a 2.9 mm grid, half a step (1.5 mm) per coordinate at most
    _, depth = render(write(tmp_path / "room.glb", room_glb(png_bytes(texture), geometry="draco", draco_bits=11)))
    difference = np.abs(depth - plain_room[1]).max()
    assert 1e-4 < difference < 6.0 / (2 ** 11 - 1) / 2 * np.sqrt(3)


@pytest.mark.parametrize("codec", ["uastc", "etc1s"])
def test_ktx2_textures_render_within_the_basis_codecs_own_error(tmp_path, plain_room, texture, ktx2, codec):
    decoded = np.asarray(basisu.open(ktx2[codec]).transcode(basisu.Target.RGBA8).data)[..., :3].astype(np.int64)
    codec_error = np.abs(decoded - texture)   # measured: uastc max 4, mean 0.73; etc1s max 14, mean 1.8
    path = write(tmp_path / "room.basis.glb", room_glb(ktx2[codec], ktx2=True))
    walls = next(part for part in load_scene(path).parts if part.name == "walls")
    assert np.array_equal(walls.texture, decoded)
    size = len(texture)
    assert [level.shape for level in walls.texture_mips] == [(size >> k, size >> k, 3) for k in range(1, 8)]
    assert walls.texture_sampler == {"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}

    # Level 0 alone (the file's own mip levels, which minified pixels read, are each coded apart).
    plain_rgb, _ = render(write(tmp_path / "room.glb", room_glb(png_bytes(texture))), texture_lod=False)
    rgb, depth = render(path, texture_lod=False)
    assert np.array_equal(depth, plain_room[1])
    error = np.abs(rgb - plain_rgb)   # bilinear filtering averages texels, so it can only shrink the error
    assert error.max() <= codec_error.max() and error.mean() <= codec_error.mean()
    assert error.max() > 0   # the codec is lossy: this is the decoded KTX2, not a fallback image


def test_texture_transform_and_tex_coord_give_the_picture_of_transformed_uvs(tmp_path, texture):
    transform = {"offset": [0.25, -0.1], "rotation": 0.3, "scale": [1.5, 0.75]}
    baked_rgb, baked_depth = render(write(tmp_path / "baked.glb", room_glb(png_bytes(texture),
                                                                          baked_transform=transform)))
    rgb, depth = render(write(tmp_path / "transform.glb", room_glb(png_bytes(texture), transform=transform)))
    assert np.array_equal(depth, baked_depth)
    # the same uv up to float32 rounding: a few pixels land on the other side of a filtering step
    error = np.abs(rgb - baked_rgb).max(axis=-1)
    assert (error > 1).mean() < 1e-3
    untransformed_rgb, _ = render(write(tmp_path / "plain.glb", room_glb(png_bytes(texture))))
    assert (np.abs(untransformed_rgb - rgb).max(axis=-1) > 1).mean() > 0.5


def test_unlit_materials_are_accepted_as_they_render_unlit_anyway(tmp_path, plain_room, texture):
    path = write(tmp_path / "room.glb", room_glb(png_bytes(texture), unlit=True))
    rgb, depth = render(path)
    assert np.array_equal(rgb, plain_room[0]) and np.array_equal(depth, plain_room[1])
    ceiling = next(part for part in load_scene(path).parts if part.name == "ceiling")
    assert ceiling.color.tolist() == [204, 153, 51]


def a_triangle_glb(**document) -> bytes:
    writer = GlbWriter()
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    attributes = {"POSITION": writer.accessor(positions, writer.view(positions.tobytes()), "VEC3")}
    writer.json["meshes"].append({"primitives": [{"attributes": attributes}]})
    writer.json["nodes"].append({"mesh": 0})
    writer.json["scenes"][0]["nodes"].append(0)
    writer.json.update(document)
    return writer.glb()


def test_a_required_extension_that_is_not_supported_is_a_one_line_error_naming_it(tmp_path):
    path = write(tmp_path / "lights.glb", a_triangle_glb(extensionsRequired=["KHR_mesh_gpu_instancing"],
                                                         extensionsUsed=["KHR_mesh_gpu_instancing"]))
    with pytest.raises(InputError) as caught:
        load_scene(path)
    assert caught.value.file == str(path) and caught.value.field == "extensionsRequired"
    assert "KHR_mesh_gpu_instancing is not supported" in caught.value.one_line()
    assert "\n" not in caught.value.one_line()
    # merely used (optional by the spec's definition): the file renders without it
    used_only = write(tmp_path / "used.glb", a_triangle_glb(extensionsUsed=["KHR_mesh_gpu_instancing"]))
    assert load_scene(used_only).triangle_count == 1


@pytest.mark.parametrize("module, geometry, textures_in_ktx2", [("DracoPy", "draco", False), ("opengl_basisu", "plain", True),
                                                   ("meshopt", "meshopt", False)])
def test_a_missing_decoder_package_is_named_when_a_file_needs_it(tmp_path, monkeypatch, texture, ktx2, module,
                                                                 geometry, textures_in_ktx2):
    pytest.importorskip("meshopt")
    image = ktx2["etc1s"] if textures_in_ktx2 else png_bytes(texture)
    path = write(tmp_path / "room.glb", room_glb(image, ktx2=textures_in_ktx2, geometry=geometry))
    monkeypatch.setitem(sys.modules, module, None)   # as if it were not installed
    with pytest.raises(InputError, match=f"needs the Python package {module}: pip install '{module}'"):
        load_scene(path)


def test_ktx2_data_that_do_not_decode_are_a_texture_error(tmp_path, ktx2):
    broken = bytearray(ktx2["etc1s"])
    broken[80:] = bytes(len(broken) - 80)
    path = write(tmp_path / "room.glb", room_glb(bytes(broken), ktx2=True))
    with pytest.raises(InputError) as caught:
        load_scene(path)
    assert caught.value.field == "texture" and "images[0]" in caught.value.message


@pytest.mark.slow
def test_the_hm3d_recipe_builds_from_basis_glb_scenes_named_by_bare_ids(tmp_path, ktx2):
    scene_dir = tmp_path / "scene_datasets" / "hm3d" / "train" / "00800-TEEsavR23oF"
    scene_dir.mkdir(parents=True)
    write(scene_dir / "TEEsavR23oF.basis.glb", room_glb(ktx2["etc1s"], ktx2=True))
    episodes, gt = [], {}
    for number, scene_id in enumerate(["TEEsavR23oF", "hm3d/train/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"]):
        episodes.append({"episode_id": number, "scene_id": scene_id, "start_position": [0.0, 0.0, 1.0],
                         "start_rotation": [0.0, 0.0, 0.0, 1.0], "instruction": {"instruction_text": "walk ahead"},
                         "goals": [{"position": [0.0, 0.0, 0.5], "radius": 3.0}]})
        gt[str(number)] = {"actions": [1, 2, 1, 0], "locations": [[0.0, 0.0, 1.0], [0.0, 0.0, 0.75], [-0.06, 0.0, 0.51]]}
    split_dir = tmp_path / "scalevln" / "train"
    split_dir.mkdir(parents=True)
    (split_dir / "train.json.gz").write_bytes(gzip.compress(json.dumps({"episodes": episodes}).encode()))
    (split_dir / "train_gt.json.gz").write_bytes(gzip.compress(json.dumps(gt).encode()))

    recipe = load_recipe(RECIPES / "hm3d.yaml", {
        "inputs.path": str(tmp_path / "scalevln"), "inputs.scenes_root": str(tmp_path / "scene_datasets"),
        "inputs.up_axis": "y",   # the test room is written Y-up, as glTF defines; HM3D's scans are Z-up
        "camera.width": 32, "camera.height": 32, "panorama.face_size": 32, "workers": 1,
        "inputs.extra_columns": ["scene_id_as_written"], "output.dir": str(tmp_path / "out")})
    summary = dataforge.build(recipe, progress=False)
    assert summary.episodes == 2 and summary.skipped_episodes == []
    rows = pq.read_table(tmp_path / "out" / "data" / "steps").to_pylist()
    assert {row["scene_id"] for row in rows} == {"hm3d/train/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"}
    assert {row["scene_id_as_written"] for row in rows} == {episode["scene_id"] for episode in episodes}


def test_quantised_positions_are_scaled_by_their_node_as_khr_mesh_quantization_has_it(tmp_path):
    writer = GlbWriter()
    positions = np.array([[0, 0, 0], [1000, 0, 0], [0, 2000, 0], [0, 0, -3000]], np.int16)
    view = writer.view(np.pad(positions, ((0, 0), (0, 1))).tobytes(), byteStride=8)   # padded to 4-byte rows
    writer.json["accessors"].append({"componentType": 5122, "count": 4, "type": "VEC3", "bufferView": view})
    writer.json["meshes"].append({"primitives": [{"attributes": {"POSITION": 0}, "mode": 5}]})   # a strip
    writer.json["nodes"].append({"mesh": 0, "scale": [0.001, 0.001, 0.001], "translation": [1.0, 0.0, 0.0]})
    writer.json["scenes"][0]["nodes"].append(0)
    writer.use("KHR_mesh_quantization")
    (part,) = load_scene(write(tmp_path / "quantised.glb", writer.glb())).parts
    np.testing.assert_allclose(part.vertices, [[1, 0, 0], [2, 0, 0], [1, 2, 0], [1, 0, -3]], atol=1e-6)
    assert part.faces.tolist() == [[0, 1, 2], [2, 1, 3]]   # the strip's second triangle keeps its winding


@pytest.mark.parametrize("backend, settings", [("raycast", {}), ("pybullet", {}), ("gl", {}),
                                               ("warp", {"device": "cpu"})])
def test_a_primitive_without_a_material_renders_with_gltfs_default_material_white(tmp_path, backend, settings):
    if backend == "warp":
        pytest.importorskip("warp", reason="the warp backend needs warp-lang")
    writer = GlbWriter()
    corners = np.array([[-5, -5, -2], [5, -5, -2], [5, 5, -2], [-5, 5, -2]], np.float32)   # fills the view
    position = writer.accessor(corners, writer.view(corners.tobytes()), "VEC3")
    indices = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    index = writer.accessor(indices, writer.view(indices.tobytes()), "SCALAR")
    writer.json["meshes"].append({"primitives": [{"attributes": {"POSITION": position}, "indices": index}]})
    writer.json["nodes"].append({"mesh": 0})
    writer.json["scenes"][0]["nodes"].append(0)
    scene = load_scene(write(tmp_path / "no_material.glb", writer.glb()))
    view = View(np.zeros(3), np.eye(3), Camera(16, 16, 90.0))
    with create_renderer(backend, scene, **settings) as renderer:
        rgb, depth = renderer.render([view])
    assert np.all(depth > 0)
    assert rgb.min() == 255   # baseColorFactor (1, 1, 1, 1), not trimesh's grey 102
