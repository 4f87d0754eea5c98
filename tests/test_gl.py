"""The gl backend (OpenGL through a headless EGL context) against the ray caster, and what only it has: mipmaps
and glTF samplers, back-face and frustum culling, batches, one context per process, its start-up errors.

Agreement is measured on the demo house, a glb with node transforms and a checker floor: geometry (hit/miss,
depth) agrees everywhere away from silhouette edges; colour agrees to 50-60 dB when both sample textures
bilinearly at full resolution (a sampler without mipmaps) and to 27-52 dB per distance band with both
mipmapped (the default), where only the level of detail is chosen differently.
"""
import dataclasses
import math
import multiprocessing
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest

from dataforge.description import DatasetDescription
from dataforge.errors import InputError
from dataforge.geometry import Camera, Pose, View, rotation_x, rotation_y
from dataforge.panorama import cubemap_views
from dataforge.render import check_renderer, create_renderer, gl
from dataforge.scenes import MeshPart, Scene, load_scene
from render_helpers import SENSOR_HEIGHT, demo_house

GL_LINEAR, GL_NEAREST = 0x2601, 0x2600
GL_REPEAT, GL_CLAMP_TO_EDGE, GL_MIRRORED_REPEAT = 0x2901, 0x812F, 0x8370
FACE = Camera(224, 224, 90.0)


# --- scenes and measures --------------------------------------------------------------------------------------


def textured_glb(path):
    poses = [Pose([0.2, 0.0, 0.1], 0.3), Pose([0.0, 0.0, -0.5], 2.0)]
    return load_scene(path), [view for pose in poses for view in cubemap_views(pose, 224, SENSOR_HEIGHT)]


CHECK_M = 0.156  # metres per check, as in issue 16's measurement
CHECKER_TEXTURE = np.repeat(((np.add.outer(np.arange(128) // 8, np.arange(128) // 8) % 2) * 200 + 30)
                            .astype(np.uint8)[..., None], 3, axis=2)  # 16 x 16 checks of grey 30 and 230


def checker_floor():
    """An 80 x 80 m floor of 15.6 cm checks seen from 1.25 m, looking 17 degrees down, three ways."""
    half = 40.0
    corners = np.array([[-half, 0, half], [half, 0, half], [half, 0, -half], [-half, 0, -half]], np.float32)
    floor = MeshPart(corners, np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.zeros(3, np.uint8),
                     uv=corners[:, [0, 2]] * np.float32([1, -1]) / (16 * CHECK_M), texture=CHECKER_TEXTURE)
    views = [View([0.03, SENSOR_HEIGHT, 0.07], rotation_y(yaw) @ rotation_x(-0.3), FACE) for yaw in (0.1, 0.9, 2.0)]
    return Scene([floor], path="checker-floor"), views


@pytest.fixture(scope="module", params=["demo house", "textured glb", "checker floor"])
def agreement_scene(request, scene_textured_glb):
    return request.param, *{"demo house": demo_house, "checker floor": checker_floor,
                            "textured glb": lambda: textured_glb(scene_textured_glb)}[request.param]()


def away_from_silhouettes(depth: np.ndarray) -> np.ndarray:
    """(N, H, W) pixels whose 3 x 3 neighbourhood is all hit or all missed, and when hit spans less than a
    10 % depth step: the pixels that no silhouette edge crosses."""
    n, h, w = depth.shape
    padded = np.pad(depth, ((0, 0), (1, 1), (1, 1)), mode="edge")
    around = np.stack([padded[:, i:i + h, j:j + w] for i in range(3) for j in range(3)])
    hits = around > 0
    nearest = np.where(hits, around, np.inf).min(axis=0)
    farthest = np.where(hits, around, 0.0).max(axis=0)
    return (~hits).all(axis=0) | (hits.all(axis=0) & (farthest <= 1.1 * nearest))


def psnr_db(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    mse = float(((a.astype(np.float64) - b)[mask] ** 2).mean())
    return 10 * math.log10(255.0 ** 2 / max(mse, 1e-12))


def render_both(scene, views, **gl_settings):
    with create_renderer("raycast", scene) as raycast, create_renderer("gl", scene, **gl_settings) as rasteriser:
        return raycast.render(views), rasteriser.render(views)


def without_mipmaps(scene: Scene) -> Scene:
    """The scene with every texture sampled bilinearly from its full-resolution image (no mipmaps), in both."""
    return Scene([dataclasses.replace(p, texture_sampler={"minFilter": GL_LINEAR}) for p in scene.parts], scene.path)


# --- agreement with the ray caster ----------------------------------------------------------------------------


def test_geometry_agrees_with_raycast(agreement_scene):
    """Hit/miss on >= 99.5 % of the pixels away from silhouettes and z-depth within 1 % on >= 99 % of the
    pixels both hit (measured: 100 % and >= 99.99 %)."""
    name, scene, views = agreement_scene
    (_, depth_ray), (_, depth_gl) = render_both(scene, views)
    clear = away_from_silhouettes(depth_ray)
    assert clear.mean() > 0.9
    assert ((depth_ray > 0) == (depth_gl > 0))[clear].mean() >= 0.995
    both = (depth_ray > 0) & (depth_gl > 0)
    assert both.mean() > 0.3  # the glb has no walls or ceiling
    assert (np.abs(depth_gl[both] / depth_ray[both] - 1) <= 0.01).mean() >= 0.99
    assert (depth_gl[depth_gl == 0] == 0).all() and depth_gl.dtype == np.float32


# Measured at these views: demo house 50.5 dB, textured glb 59.0 dB, checker floor 61.5 dB. What is left is
# filtering precision (llvmpipe's 8-bit bilinear weights against OpenCV's 1/32 texel) and the few pixels where
# the two pick different triangles at a crease.
BILINEAR_PSNR_DB = {"demo house": 47.0, "textured glb": 55.0, "checker floor": 57.0}


def test_colours_match_raycast_when_both_sample_textures_bilinearly(agreement_scene):
    name, scene, views = agreement_scene
    (rgb_ray, depth_ray), (rgb_gl, depth_gl) = render_both(without_mipmaps(scene), views)
    mask = away_from_silhouettes(depth_ray) & (depth_ray > 0) & (depth_gl > 0)
    assert psnr_db(rgb_ray, rgb_gl, mask) >= BILINEAR_PSNR_DB[name]
    assert (rgb_gl[depth_gl == 0] == 0).all()


# With mipmaps (the default in both, as habitat-sim renders) the two differ only in how they pick the level of
# detail: raycast from one isotropic ray cone per pixel, OpenGL from the longer screen-axis derivative per 2x2
# quad, and without anisotropic filtering either. Measured per distance band at these views, 0-2 / 2-4 / 4-8 m:
# demo house 45.8 / 44.7 / 44.2 dB, textured glb 51.6 / 33.8 / 27.1 dB (its slanted crates and floor, where the
# two level choices part most), checker floor 41.7 / 32.6 / 31.8 dB; before raycast had level of detail the
# same views gave 30.8 / 30.7 / 30.6, 50.6 / 27.5 / 17.5 and 35.5 / 17.3 / 10.3 dB. The bounds sit 1.5 dB below.
MIPMAPPED_PSNR_DB = {"demo house": {(0, 2): 44.0, (2, 4): 43.0, (4, 8): 42.5},
                     "textured glb": {(0, 2): 50.0, (2, 4): 32.0, (4, 8): 25.5},
                     "checker floor": {(0, 2): 40.0, (2, 4): 31.0, (4, 8): 30.0}}


def test_mipmapped_colours_against_raycast_per_distance_band(agreement_scene):
    name, scene, views = agreement_scene
    (rgb_ray, depth_ray), (rgb_gl, depth_gl) = render_both(scene, views)
    solid = away_from_silhouettes(depth_ray) & (depth_ray > 0) & (depth_gl > 0)
    for (near_m, far_m), bound_db in MIPMAPPED_PSNR_DB[name].items():
        band = solid & (depth_ray >= near_m) & (depth_ray < far_m)
        assert band.sum() > 5000
        assert psnr_db(rgb_ray, rgb_gl, band) >= bound_db, f"{near_m}-{far_m} m"


def local_std(rgb: np.ndarray) -> np.ndarray:
    """(N, H, W) standard deviation of grey levels over each pixel's 7 x 7 neighbourhood."""
    grey = rgb.astype(np.float32).mean(axis=-1)
    means = np.stack([cv2.blur(g, (7, 7)) for g in grey])
    squares = np.stack([cv2.blur(g * g, (7, 7)) for g in grey])
    return np.sqrt(np.maximum(squares - means ** 2, 0.0))


def test_mipmaps_smooth_a_distant_checker_floor():
    """Beyond 4 m a check is a few pixels or less: sampled from the mip chain it fades to the checker's mean
    grey (local std measured 18 and 11 levels at 4-8 and 8+ m), where full-resolution samples alias (~90)."""
    scene, views = checker_floor()
    (_, depth), (rgb_gl, _) = render_both(scene, views)
    texture_std = float(CHECKER_TEXTURE.std())  # 100 levels
    for near_m, far_m, most in ((4, 8, 0.25), (8, 1e9, 0.15)):
        band = (depth >= near_m) & (depth < far_m)
        assert band.sum() > 5000
        assert local_std(rgb_gl)[band].mean() <= most * texture_std, f"{near_m}-{far_m} m"
    far = depth >= 8
    assert abs(rgb_gl[far].mean() - CHECKER_TEXTURE.mean()) < 10


# --- glTF samplers --------------------------------------------------------------------------------------------

ROW_TEXTURE = np.zeros((1, 4, 3), np.uint8)
ROW_TEXTURE[0, :, 0] = [0, 80, 160, 240]
WALL_VIEW = View([0.0, 0.0, 0.0], np.eye(3), Camera(48, 8, 90.0))


def sampled_row(sampler: dict) -> np.ndarray:
    """Red channel of the middle row of a wall that spans the view exactly, u from -1 to 2 (3 periods of the
    4-texel row, so every texel covers 4 pixels: magnified)."""
    corners = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1]], np.float32)
    uv = np.array([[-1, 0], [2, 0], [2, 1], [-1, 1]], np.float32)
    part = MeshPart(corners, np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.zeros(3, np.uint8), uv=uv,
                    texture=ROW_TEXTURE, texture_sampler=sampler)
    with create_renderer("gl", Scene([part])) as renderer:
        rgb, _ = renderer.render([WALL_VIEW])
    return rgb[0, 4, :, 0].astype(int)


def expected_texels(wrap) -> np.ndarray:
    u = -1 + 3 * (np.arange(48) + 0.5) / 48
    if wrap == GL_REPEAT:
        texel = np.floor((u % 1) * 4)
    elif wrap == GL_CLAMP_TO_EDGE:
        texel = np.clip(np.floor(u * 4), 0, 3)
    else:  # mirrored: 0..1 forwards, 1..2 backwards
        m = u % 2
        texel = np.minimum(np.floor(np.where(m > 1, 2 - m, m) * 4), 3)
    return ROW_TEXTURE[0, texel.astype(int), 0]


@pytest.mark.parametrize("wrap", [GL_REPEAT, GL_CLAMP_TO_EDGE, GL_MIRRORED_REPEAT],
                         ids=["repeat", "clamp", "mirrored"])
def test_sampler_wrap_modes_with_nearest_magnification(wrap):
    row = sampled_row({"magFilter": GL_NEAREST, "wrapS": wrap, "wrapT": wrap})
    np.testing.assert_array_equal(row, expected_texels(wrap))


def test_default_magnification_is_bilinear_as_in_raycast():
    """Without a sampler, a magnified texture is interpolated between texel centres, as shading.py does."""
    from dataforge.render.texture_filter import sample_texture

    u = -1 + 3 * (np.arange(48) + 0.5) / 48
    expected = sample_texture(ROW_TEXTURE, np.stack([u, np.full(48, 0.5)], axis=1).astype(np.float32))[:, 0]
    assert np.abs(sampled_row(None) - expected.astype(int)).max() <= 1


# --- faces, culling, batches ----------------------------------------------------------------------------------


def test_back_faces_are_drawn_unless_culling_is_asked_for():
    """A counter-clockwise quad facing +Z, seen from in front and from behind."""
    quad = MeshPart(np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32),
                    np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.array([50, 100, 150], np.uint8))
    front = View([0.0, 0.0, 2.0], np.eye(3), Camera(32, 32, 90.0))
    behind = View([0.0, 0.0, -2.0], rotation_y(math.pi), Camera(32, 32, 90.0))
    for cull, seen_from_behind in ((False, True), (True, False)):
        with create_renderer("gl", Scene([quad]), cull_back_faces=cull) as renderer:
            _, depth = renderer.render([front, behind])
        assert depth[0, 16, 16] == pytest.approx(2.0, rel=1e-5)
        assert (depth[1, 16, 16] > 0) == seen_from_behind


def test_frustum_culling_skips_chunks_outside_the_view_and_changes_no_pixel():
    scene, views = demo_house()
    mesh = gl.SceneMesh.build(scene, chunk_faces=32)
    visible = [gl.boxes_in_frustum(gl.frustum_planes(view, 0.01), mesh.chunk_centre, mesh.chunk_half)
               for view in views]
    assert len(mesh.chunk_part) > 100 and np.mean(visible) < 0.5  # a 90-degree face sees under half of them
    with create_renderer("gl", scene, chunk_faces=32) as fine, \
            create_renderer("gl", scene, chunk_faces=10 ** 6) as whole:
        for a, b in zip(fine.render(views), whole.render(views)):
            np.testing.assert_array_equal(a, b)


def test_boxes_behind_or_beside_the_camera_are_culled():
    view = View([0.0, 1.0, 0.0], rotation_y(0.5), Camera(64, 48, 90.0))
    ahead = -5 * view.rotation[:, 2] + view.origin  # 5 m along the view axis
    centres = np.array([ahead, view.origin + 5 * view.rotation[:, 2], ahead + 20 * view.rotation[:, 0],
                        view.origin + 0.5 * view.rotation[:, 0]])
    halves = np.array([[0.1] * 3, [0.1] * 3, [0.1] * 3, [1.0] * 3])  # the last one contains the eye
    inside = gl.boxes_in_frustum(gl.frustum_planes(view, 0.01), centres, halves)
    assert inside.tolist() == [True, False, False, True]


def test_a_view_renders_the_same_alone_and_among_others():
    scene, views = demo_house()
    views = views[:7]
    with create_renderer("gl", scene) as renderer:
        rgb, depth = renderer.render(views)
        for k, view in enumerate(views):
            alone_rgb, alone_depth = renderer.render([view])
            np.testing.assert_array_equal(rgb[k], alone_rgb[0])
            np.testing.assert_array_equal(depth[k], alone_depth[0])


# --- device, start-up errors, processes -----------------------------------------------------------------------


def test_every_built_in_backend_names_its_device():
    scene, _ = checker_floor()
    assert check_renderer("raycast") == "open3d-embree cpu"
    assert check_renderer("pybullet") == "pybullet tinyrenderer cpu"
    with create_renderer("gl", scene) as renderer:
        assert renderer.device == check_renderer("gl") != ""  # e.g. "llvmpipe (LLVM 15.0.6, 256 bits)"
    for name in ("raycast", "pybullet"):
        with create_renderer(name, scene) as renderer:
            assert renderer.device == check_renderer(name)


@pytest.mark.parametrize("variable, value, package", [
    ("GLCONTEXT_LINUX_LIBEGL", "/nowhere/libEGL.so.1", "libegl1"),
    ("GLCONTEXT_LINUX_LIBGL", "/nowhere/libGL.so.1", "libgl1"),
    ("__EGL_VENDOR_LIBRARY_FILENAMES", "/nowhere/50_mesa.json", "libegl-mesa0"),  # no EGL driver at all
    ("LIBGL_DRIVERS_PATH", "/nowhere", "libgl1-mesa-dri"),  # Mesa without its llvmpipe driver
], ids=["no libEGL", "no libGL", "no EGL vendor", "no Mesa driver"])
def test_a_renderer_that_cannot_start_is_one_line_naming_the_package(monkeypatch, variable, value, package):
    monkeypatch.setenv(variable, value)
    with pytest.raises(InputError) as err:
        gl.probe_device.__wrapped__()
    message = str(err.value)
    assert err.value.field == "renderer.name" and "\n" not in message
    assert message.startswith("renderer.name: the gl renderer cannot start") and package in message


def test_a_missing_system_library_is_named_before_any_context_is_tried(monkeypatch):
    monkeypatch.setattr(gl.ctypes.util, "find_library", lambda name: None if name == "EGL" else "libGL.so.1")
    with pytest.raises(InputError, match=r"libEGL.so.1 is missing \(Debian/Ubuntu: apt-get install libegl1\)"):
        gl.probe_device.__wrapped__()


def test_llvmpipe_threads_are_fixed_per_process():
    scene, views = checker_floor()
    with create_renderer("gl", scene) as renderer:
        renderer.render(views[:1])
    with pytest.raises(InputError) as err:
        with create_renderer("gl", scene, threads=2) as renderer:
            renderer.render(views[:1])
    assert err.value.field == "renderer.settings.threads"


def _render_in_child(scene, views, queue):
    with create_renderer("gl", scene) as renderer:
        queue.put(renderer.render(views))


def test_a_forked_worker_makes_its_own_context_and_renders_the_same():
    """The parent holds a context (threads 0, as every default gl renderer here); the child's renderer makes
    its own, found by pid, and draws the same bytes."""
    scene, views = checker_floor()
    with create_renderer("gl", scene) as renderer:
        expected = renderer.render(views)
        parent_context = gl.process_context(0)
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(target=_render_in_child, args=(scene, views, queue))
    child.start()
    rgb, depth = queue.get(timeout=60)
    child.join(timeout=60)
    assert child.exitcode == 0 and gl.process_context(0) is parent_context
    np.testing.assert_array_equal(rgb, expected[0])
    np.testing.assert_array_equal(depth, expected[1])


@pytest.mark.slow
def test_a_child_of_a_process_with_rasteriser_threads_gets_an_error_not_a_hang():
    """llvmpipe's threads do not survive fork, and a child that made a context anyway would hang."""
    script = textwrap.dedent("""
        import multiprocessing, numpy as np
        from dataforge.errors import InputError
        from dataforge.render import create_renderer
        from dataforge.scenes import MeshPart, Scene
        from dataforge.geometry import Camera, View
        part = MeshPart(np.array([[-1, -1, -2], [1, -1, -2], [0, 1, -2]], np.float32),
                        np.array([[0, 1, 2]], np.int32), np.array([9, 9, 9], np.uint8))
        view = View([0, 0, 0], np.eye(3), Camera(16, 16, 90.0))
        create_renderer("gl", Scene([part]), threads=1).render([view])

        def child():
            try:
                create_renderer("gl", Scene([part]), threads=1).render([view])
            except InputError as err:
                print(err)

        process = multiprocessing.get_context("fork").Process(target=child)
        process.start()
        process.join(60)
        print("exit", process.exitcode)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert "cannot start in a process forked from one that holds an OpenGL context" in done.stdout, done.stderr
    assert done.stdout.strip().endswith("exit 0")


# --- builds ---------------------------------------------------------------------------------------------------


@pytest.fixture
def gl_build(tmp_path, eco_small, eco_cache, monkeypatch):
    """``build(name, **options) -> BuildSummary`` of the small demo recipe rendered by gl."""
    from pathlib import Path

    from dataforge.builder import build
    from dataforge.recipe import load_recipe

    monkeypatch.setenv("DATAFORGE_CACHE", str(eco_cache))
    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml")

    def run(name, **options):
        overrides = {**eco_small, "renderer.name": "gl", "inputs.synthetic.episodes": 3, "inputs.limit": 3,
                     "output.shard_bytes": "200KB"}
        return build(recipe.with_overrides(out=tmp_path / name, overrides=overrides), progress=False, **options)

    return run


@pytest.mark.slow
def test_gl_builds_are_deterministic_across_runs_and_worker_processes(gl_build):
    first = gl_build("first")
    again = gl_build("again")
    forked = gl_build("forked", workers=2)
    assert first.shards >= 2 and first.samples > 0
    assert again.content_hash == first.content_hash == forked.content_hash
    renderer = DatasetDescription.read(forked.out_dir).renderer  # each worker's GL_RENDERER, once
    assert (renderer.name, renderer.devices) == ("gl", (check_renderer("gl"),))


@pytest.mark.slow
@pytest.mark.skipif(__import__("importlib").util.find_spec("ray") is None, reason="Ray is not installed")
def test_a_gl_build_on_ray_matches_the_local_one(gl_build):
    local = gl_build("local")
    on_ray = gl_build("ray", workers=2, executor="ray")
    assert on_ray.content_hash == local.content_hash


def closed_rooms(rooms: int = 3) -> Scene:
    """Closed boxes in a row (like benchmarks/bench_scale.py), each of 12,288 triangles facing in."""
    import trimesh

    parts = []
    for index in range(rooms):
        box = trimesh.creation.box((4.0, 3.0, 4.0))
        for _ in range(5):
            box = box.subdivide()
        box.invert()
        box.apply_translation([index * 4.2, 1.5, 0.0])
        parts.append(MeshPart(box.vertices.astype(np.float32), box.faces.astype(np.int32),
                              np.array([60 * index, 100, 200 - 60 * index], np.uint8)))
    return Scene(parts, path="closed-rooms")


def primitives_drawn(renderer, views) -> int:
    """Triangles the renderer's draw calls sent down the pipeline (an OpenGL primitives query around them)."""
    query = renderer._resources().ctx.query(primitives=True)
    with query:
        renderer.render(views)
    return query.primitives


def test_chunks_hidden_behind_drawn_ones_are_skipped_and_no_pixel_changes(monkeypatch):
    """From inside a closed room every other room is hidden by its walls."""
    monkeypatch.setattr(gl, "FIRST_WAVE", 1)  # so that these few chunks are tested at all
    scene = closed_rooms()
    views = cubemap_views(Pose([0.3, 0.0, 0.2], math.pi / 2 - 0.2), 96, SENSOR_HEIGHT)  # yaw pi/2 faces -X
    views += cubemap_views(Pose([4.4, 0.0, -0.5], 0.4), 96, SENSOR_HEIGHT)
    with create_renderer("gl", scene, chunk_faces=1024) as culled, \
            create_renderer("gl", scene, chunk_faces=1024, occlusion_culling=False) as drawn:
        for a, b in zip(culled.render(views), drawn.render(views)):
            np.testing.assert_array_equal(a, b)
        # measured 0.67: the chunks whose boxes straddle the camera's plane cannot be tested
        assert primitives_drawn(culled, views) < 0.75 * primitives_drawn(drawn, views)


@pytest.mark.parametrize("backend", ["gl", "raycast"])
def test_a_files_own_mip_levels_are_used(backend):
    """A texture whose file carries its mip levels (KTX2): seen from far away, the pixels show the levels' colour
    (here a flat green the full-resolution image does not contain), not a filtered level 0."""
    level0 = np.zeros((64, 64, 3), np.uint8)
    level0[..., 0] = 200
    mips = [np.full((64 >> k, 64 >> k, 3), (0, 180, 0), np.uint8) for k in range(1, 7)]
    corners = np.array([[-1, -1, -40], [1, -1, -40], [1, 1, -40], [-1, 1, -40]], np.float32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    part = MeshPart(corners, np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.zeros(3, np.uint8), uv=uv,
                    texture=level0, texture_mips=mips)
    with create_renderer(backend, Scene([part])) as renderer:
        rgb, depth = renderer.render([View([0.0, 0.0, 0.0], np.eye(3), Camera(64, 64, 90.0))])
    assert depth[0, 32, 32] == pytest.approx(40.0)
    np.testing.assert_array_equal(rgb[0, 32, 32], [0, 180, 0])
