"""Loading scene meshes (glb, gltf, obj+mtl, ply) into per-material parts in the Habitat frame."""
import json
import os

import numpy as np
import pytest
import trimesh
from PIL import Image

from dataforge.errors import InputError
from dataforge.gltf_samplers import TextureSampler
from dataforge.scenes import canonical_scene_id, get_scene, load_scene, resolve_scene_path
from dataforge.synthetic import write_house

CHECKER = np.kron(np.array([[[255, 0, 0], [0, 0, 255]], [[0, 255, 0], [255, 255, 0]]], dtype=np.uint8),
                  np.ones((4, 4, 1), dtype=np.uint8))   # 8 x 8 RGB, four coloured quadrants


def textured_box(material, offset=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    box.apply_translation(offset)
    uv = (box.vertices[:, [0, 2]] + 0.5) * 2.0   # 0..2: the texture repeats twice
    box.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return box


def flat_box(name, rgb, offset) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    box.apply_translation(offset)
    box.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(name=name, baseColorFactor=(*rgb, 255)))
    return box


def vertex_coloured_sphere(offset) -> trimesh.Trimesh:
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    sphere.apply_translation(offset)
    colours = np.random.default_rng(0).integers(0, 256, (len(sphere.vertices), 4), dtype=np.uint8)
    sphere.visual = trimesh.visual.ColorVisuals(sphere, vertex_colors=colours)
    return sphere


@pytest.fixture
def multi_material_glb(tmp_path):
    """A glb like an HM3D scene: one textured material instanced at two nodes, a flat PBR colour and a
    vertex-coloured mesh."""
    wood = trimesh.visual.material.PBRMaterial(name="wood", baseColorTexture=Image.fromarray(CHECKER))
    scene = trimesh.Scene()
    box = textured_box(wood)
    scene.add_geometry(box, geom_name="crate", node_name="crate_a")
    scene.add_geometry(box, geom_name="crate", node_name="crate_b",
                       transform=trimesh.transformations.translation_matrix([5.0, 0.0, 0.0]))
    scene.add_geometry(flat_box("red paint", (200, 20, 20), (0.0, 3.0, 0.0)), geom_name="red_block")
    scene.add_geometry(vertex_coloured_sphere((0.0, 0.0, -4.0)), geom_name="ball")
    path = tmp_path / "scene.glb"
    path.write_bytes(scene.export(file_type="glb"))
    return path, box


def test_glb_gives_one_part_per_material_with_node_transforms_applied(multi_material_glb):
    path, box = multi_material_glb
    scene = load_scene(path)
    parts = {part.name: part for part in scene.parts}
    assert sorted(parts) == ["red paint", "vertex_colors", "wood"]

    wood = parts["wood"]   # both instances merged, the second one moved 5 m along +X
    assert np.array_equal(wood.texture, CHECKER) and len(wood.faces) == 2 * len(box.faces)
    assert wood.vertices.dtype == np.float32 and wood.faces.dtype == np.int32
    expected = np.concatenate([box.vertices, box.vertices + [5.0, 0.0, 0.0]])
    np.testing.assert_allclose(np.sort(wood.vertices, axis=0), np.sort(expected, axis=0), atol=1e-6)
    np.testing.assert_allclose(wood.uv[: len(box.vertices)], box.visual.uv, atol=1e-6)
    assert wood.vertex_colors is None

    red = parts["red paint"]
    assert red.color.tolist() == [200, 20, 20] and red.texture is None and red.vertex_colors is None
    ball = parts["vertex_colors"]
    assert ball.vertex_colors.shape == (len(ball.vertices), 3) and ball.texture is None
    np.testing.assert_allclose(scene.bounds, [[-0.5, -0.5, -4.3], [5.5, 3.25, 0.5]], atol=1e-5)


def test_texture_is_multiplied_by_the_pbr_base_colour_factor(tmp_path):
    half_red = trimesh.visual.material.PBRMaterial(name="tinted", baseColorTexture=Image.fromarray(CHECKER),
                                                   baseColorFactor=(255, 128, 0, 255))
    path = tmp_path / "tinted.glb"
    path.write_bytes(trimesh.Scene(textured_box(half_red)).export(file_type="glb"))
    texture = load_scene(path).parts[0].texture
    assert texture[0, 0].tolist() == [255, 0, 0] and texture[0, 7].tolist() == [0, 0, 0]   # red, blue
    assert texture[7, 7].tolist() == [255, 128, 0]                                         # yellow


def test_obj_with_mtl_texture_and_a_flat_diffuse_material(tmp_path):
    painted = trimesh.visual.material.SimpleMaterial(name="painted", image=Image.fromarray(CHECKER),
                                                     diffuse=(255, 255, 255, 255))
    plain = trimesh.visual.material.SimpleMaterial(name="plain", diffuse=(10, 200, 30, 255))
    crate = textured_box(painted)
    block = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    block.apply_translation([0.0, 2.0, 0.0])
    block.visual = trimesh.visual.TextureVisuals(material=plain)
    trimesh.Scene([crate, block]).export(tmp_path / "room.obj")
    assert any(name.endswith(".png") for name in os.listdir(tmp_path))   # the texture sits beside the mtl

    parts = {part.name: part for part in load_scene(tmp_path / "room.obj").parts}
    assert np.array_equal(parts["painted"].texture, CHECKER)
    assert len(parts["painted"].uv) == len(parts["painted"].vertices)
    assert np.array_equal(parts["painted"].uv.min(axis=0), [0.0, 0.0])
    assert np.array_equal(parts["painted"].uv.max(axis=0), [2.0, 2.0])
    assert parts["plain"].texture is None and parts["plain"].color.tolist() == [10, 200, 30]


def test_ply_vertex_colours(tmp_path):
    sphere = vertex_coloured_sphere((0.0, 0.0, 0.0))
    sphere.export(tmp_path / "ball.ply")
    (part,) = load_scene(tmp_path / "ball.ply").parts
    np.testing.assert_allclose(part.vertices, sphere.vertices, atol=1e-6)
    assert np.array_equal(part.vertex_colors, sphere.visual.vertex_colors[:, :3])
    assert np.array_equal(part.color, np.round(sphere.visual.vertex_colors[:, :3].mean(axis=0)))


def test_ply_face_colours_become_vertex_colours_on_unmerged_corners(tmp_path):
    box = trimesh.creation.box()
    face_colours = np.random.default_rng(1).integers(0, 256, (len(box.faces), 4), dtype=np.uint8)
    box.visual = trimesh.visual.ColorVisuals(box, face_colors=face_colours)
    box.export(tmp_path / "box.ply")
    (part,) = load_scene(tmp_path / "box.ply").parts
    assert part.vertices.shape == (3 * len(box.faces), 3)
    np.testing.assert_allclose(part.vertices[part.faces], box.vertices[box.faces], atol=1e-6)
    assert np.array_equal(part.vertex_colors[part.faces], np.repeat(face_colours[:, None, :3], 3, axis=1))


def test_z_up_file_is_rotated_into_habitat_y_up(tmp_path):
    # Habitat maps a Z-up file's (x, y, z) to (x, z, -y): the file's up (+Z) becomes +Y, its +Y becomes -Z
    triangle = trimesh.Trimesh([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], [[0, 1, 2]], process=False)
    triangle.export(tmp_path / "tri.ply")
    vertices = load_scene(tmp_path / "tri.ply", up_axis="z").parts[0].vertices
    np.testing.assert_array_equal(vertices, [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(load_scene(tmp_path / "tri.ply", up_axis="y").parts[0].vertices,
                                  triangle.vertices)


def test_z_up_demo_house_loads_onto_the_y_up_one(tmp_path):
    y_up = load_scene(write_house(tmp_path / "y.glb", seed=3, up_axis="y"), up_axis="y")
    z_up_file = write_house(tmp_path / "z.glb", seed=3, up_axis="z")
    assert load_scene(z_up_file, up_axis="y").bounds[1, 2] > 2.5   # in the file the walls rise along +Z
    z_up = load_scene(z_up_file, up_axis="z")

    def vertex_set(scene):
        return np.unique(np.round(np.concatenate([p.vertices for p in scene.parts]), 5), axis=0)

    np.testing.assert_allclose(vertex_set(z_up), vertex_set(y_up), atol=1e-5)
    assert z_up.bounds[0, 1] == pytest.approx(0.0, abs=1e-6)   # the floor is at y = 0 either way


def test_get_scene_caches_per_path_up_axis_and_mtime(multi_material_glb):
    path, _ = multi_material_glb
    first = get_scene(path)
    assert get_scene(str(path)) is first
    assert get_scene(path.parent / ".." / path.parent.name / path.name) is first   # same resolved path
    assert get_scene(path, up_axis="z") is not first
    assert not first.parts[0].vertices.flags.writeable   # shared between callers, so read-only
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    assert get_scene(path) is not first


def test_missing_and_unknown_up_axis_raise_input_error(tmp_path):
    with pytest.raises(InputError, match="nowhere.glb: mesh: mesh file not found"):
        load_scene(tmp_path / "nowhere.glb")
    with pytest.raises(InputError, match="nowhere.glb: mesh"):
        get_scene(tmp_path / "nowhere.glb")
    (tmp_path / "tri.ply").write_bytes(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]).export(
        file_type="ply"))
    with pytest.raises(InputError, match="up_axis: expected one of y, z, got 'x'"):
        load_scene(tmp_path / "tri.ply", up_axis="x")


@pytest.mark.parametrize("name, content, message", [
    ("empty.glb", b"", "mesh: the mesh file is empty"),
    ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "mesh: the mesh has no triangles"),
    ("broken.glb", b"glTF" + b"\x00" * 40, "mesh: cannot read the mesh"),
    ("broken.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1 2\n",
     "mesh: cannot read the mesh"),
    ("out_of_range.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "mesh: "),
])
def test_empty_or_corrupt_mesh_raises_input_error_naming_the_file(tmp_path, name, content, message):
    (tmp_path / name).write_bytes(content)
    with pytest.raises(InputError) as caught:
        load_scene(tmp_path / name)
    assert caught.value.file == str(tmp_path / name) and caught.value.field == "mesh"
    assert message in str(caught.value)


def test_obj_whose_texture_is_missing_raises_input_error(tmp_path):
    painted = trimesh.visual.material.SimpleMaterial(name="painted", image=Image.fromarray(CHECKER))
    textured_box(painted).export(tmp_path / "crate.obj")
    for texture in tmp_path.glob("*.png"):
        texture.unlink()
    with pytest.raises(InputError) as caught:
        load_scene(tmp_path / "crate.obj")
    assert caught.value.file == str(tmp_path / "crate.obj") and caught.value.field == "texture"
    assert ".png" in caught.value.message and "file not found" in caught.value.message


def test_a_texture_that_does_not_decode_is_an_error_not_a_flat_colour(tmp_path):
    painted = trimesh.visual.material.SimpleMaterial(name="painted", image=Image.fromarray(CHECKER))
    textured_box(painted).export(tmp_path / "crate.obj")
    for texture in tmp_path.glob("*.png"):
        texture.write_bytes(b"not a png")
    with pytest.raises(InputError) as caught:
        load_scene(tmp_path / "crate.obj")
    assert caught.value.file == str(tmp_path / "crate.obj") and caught.value.field == "texture"
    assert "do not decode" in caught.value.message


def test_gltf_whose_external_image_is_missing_raises_input_error(tmp_path):
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(CHECKER))
    files = trimesh.Scene(textured_box(material)).export(file_type="gltf")
    gltf = json.loads(files.pop("model.gltf"))
    gltf["images"] = [{"uri": "wall.png"}]   # the texture is a file next to the gltf, not embedded
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "model.gltf").write_text(json.dumps(gltf))
    with pytest.raises(InputError, match=r"model.gltf: texture: referenced file 'wall.png'"):
        load_scene(tmp_path / "model.gltf")
    Image.fromarray(CHECKER).save(tmp_path / "wall.png")
    assert np.array_equal(load_scene(tmp_path / "model.gltf").parts[0].texture, CHECKER)


def test_resolve_scene_path_accepts_ids_with_and_without_the_habitat_prefix(tmp_path):
    scene_file = tmp_path / "mp3d" / "abc" / "abc.glb"
    scene_file.parent.mkdir(parents=True)
    scene_file.write_bytes(b"x")
    assert resolve_scene_path(tmp_path, "mp3d/abc/abc.glb") == scene_file
    assert resolve_scene_path(tmp_path, "data/scene_datasets/mp3d/abc/abc.glb") == scene_file
    with pytest.raises(InputError) as caught:
        resolve_scene_path(tmp_path, "data/scene_datasets/mp3d/xyz/xyz.glb")
    assert caught.value.field == "scene_id"
    assert str(tmp_path / "data/scene_datasets/mp3d/xyz/xyz.glb") in caught.value.message
    assert str(tmp_path / "mp3d/xyz/xyz.glb") in caught.value.message


def test_hm3d_scene_ids_resolve_as_paths_folder_names_or_bare_ids(tmp_path):
    def scene_file(relative):
        path = tmp_path / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"x")
        return path

    train = scene_file("hm3d/train/00800-TEEsavR23oF/TEEsavR23oF.basis.glb")
    scene_file("hm3d/train/00800-TEEsavR23oF/TEEsavR23oF.glb")   # HM3D's full-resolution glb beside it
    plain_only = scene_file("hm3d/val/00829-QaLdnwvtxbs/QaLdnwvtxbs.glb")
    scan = scene_file("mp3d/17DRP5sb8fy/17DRP5sb8fy.glb")
    for scene_id in ["hm3d/train/00800-TEEsavR23oF/TEEsavR23oF.basis.glb",
                     "data/scene_datasets/hm3d/train/00800-TEEsavR23oF/TEEsavR23oF.basis.glb",
                     "TEEsavR23oF", "00800-TEEsavR23oF",
                     "hm3d-train-habitat-v0.2/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"]:   # another layout
        assert resolve_scene_path(tmp_path, scene_id) == train, scene_id
    assert resolve_scene_path(tmp_path, "QaLdnwvtxbs") == plain_only
    assert resolve_scene_path(tmp_path, "17DRP5sb8fy") == scan
    assert resolve_scene_path(tmp_path / "hm3d", "TEEsavR23oF") == train   # a root one level further down

    later = scene_file("hm3d/minival/00802-wcojb4TFT35/wcojb4TFT35.basis.glb")   # added after the first look-up
    assert resolve_scene_path(tmp_path, "wcojb4TFT35") == later
    with pytest.raises(InputError) as caught:
        resolve_scene_path(tmp_path, "00999-nowhere0000")
    assert caught.value.field == "scene_id" and "no folder nowhere0000 or <nnnnn>-nowhere0000" in caught.value.message
    scene_file("twice/train/00800-TEEsavR23oF/TEEsavR23oF.basis.glb")
    scene_file("twice/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb")
    with pytest.raises(InputError, match="'TEEsavR23oF' is ambiguous: .*train/00800-TEEsavR23oF.*val/00800"):
        resolve_scene_path(tmp_path / "twice", "TEEsavR23oF")


def test_every_spelling_of_a_scene_id_has_the_scene_file_below_the_root_as_its_canonical_id(tmp_path):
    hm3d = "hm3d/train/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"
    (tmp_path / hm3d).parent.mkdir(parents=True)
    (tmp_path / hm3d).touch()
    (tmp_path / "mp3d" / "abc").mkdir(parents=True)
    (tmp_path / "mp3d" / "abc" / "abc.glb").touch()
    for scene_id, canonical in [("TEEsavR23oF", hm3d), ("00800-TEEsavR23oF", hm3d), (hm3d, hm3d),
                                (f"data/scene_datasets/{hm3d}", hm3d), ("hm3d/train/../train/" + hm3d[11:], hm3d),
                                ("mp3d/abc/abc.glb", "mp3d/abc/abc.glb"), ("abc", "mp3d/abc/abc.glb")]:
        assert canonical_scene_id(tmp_path, resolve_scene_path(tmp_path, scene_id)) == canonical, scene_id


def test_gltf_samplers_are_read_per_material_and_default_to_trilinear_repeat(tex_transformed_glb):
    path, samplers = tex_transformed_glb
    by_name = {part.name: part.sampler for part in load_scene(path).parts}
    assert by_name["floor"] == TextureSampler()  # no sampler in the file
    assert by_name["floor"] == TextureSampler("linear", "linear_mipmap_linear", "repeat", "repeat")
    assert by_name["wall"] == TextureSampler("nearest", "linear_mipmap_nearest", "mirrored_repeat", "clamp_to_edge")
    assert by_name["panel"] == TextureSampler("linear", "nearest_mipmap_linear", "repeat", "repeat")


def test_a_sampler_value_gltf_does_not_define_names_the_field(tex_quad_glb):
    with pytest.raises(InputError, match=r"samplers\.minFilter: expected one of 9728, .* got 1234"):
        load_scene(tex_quad_glb({"quad": {"minFilter": 1234}}))
    with pytest.raises(InputError, match=r"samplers\.magFilter: expected one of 9728, 9729, got 9987"):
        load_scene(tex_quad_glb({"quad": {"magFilter": 9987}}))


@pytest.mark.parametrize("min_filter", ["nearest", "linear", "nearest_mipmap_nearest", "linear_mipmap_nearest",
                                        "nearest_mipmap_linear", "linear_mipmap_linear"])
def test_a_sampler_round_trips_through_its_gl_enums(min_filter):
    sampler = TextureSampler("nearest", min_filter, "mirrored_repeat", "clamp_to_edge")
    assert sampler.gl_enums()["minFilter"] in range(9728, 9988)
    assert TextureSampler.from_gltf(sampler.gl_enums()) == sampler


def test_obj_textures_get_the_default_sampler(tmp_path):
    mesh = textured_box(trimesh.visual.material.SimpleMaterial(image=Image.fromarray(
        np.full((4, 4, 3), 90, np.uint8))))
    mesh.export(tmp_path / "box.obj")
    (part,) = load_scene(tmp_path / "box.obj").parts
    assert part.texture is not None and part.sampler == TextureSampler()
