"""The ray caster's textures against OpenGL's (pyrender on EGL, Mesa's llvmpipe: see raster_reference.py), per
z-depth band: PSNR, and beyond 4 m the 7x7 local contrast, which aliasing inflates and mipmapping removes.

Bounds, from measurements on this machine's Mesa 22.3 (224 px, HFOV 90, eye 1.25 m):
* checker floor (15.6 cm checks): 37.6 / 32.1 / 31.9 / identical dB in the 0-2 / 2-4 / 4-8 / 8+ m bands with
  level of detail; without it 21.5 / 14.7 / 9.2 / 8.1 dB and 5x the reference's local contrast beyond 4 m.
  Bound: 30 dB. The remaining difference is at the check edges, where OpenGL's level of detail (the longer
  of the two screen-axis derivatives, per 2x2 pixel quad) and the ray cone's (one isotropic cone per pixel)
  differ by a fraction of a level.
* demo house: 47.8 / 49.0 / 45.9 dB (35.0 / 32.8 / 28.4 without). Bound: 40 dB.
* glb with node transforms and samplers: 40.8 / 33.7 / 30.5 / 46.2 dB. The wall's linear_mipmap_nearest picks
  whole levels, so where the two level estimates straddle a half level, pixels differ by a level: bound 27 dB.
"""
import numpy as np
import pytest

from raster_reference import (band_masks, interior, local_std, psnr_db, render_reference, scene_from_file,
                              scene_from_parts)

from dataforge.geometry import Camera, Pose, View, agent_view, rotation_x, rotation_y
from dataforge.render import create_renderer
from dataforge.scenes import MeshPart, Scene, load_scene

CAMERA = Camera(224, 224, 90.0)


def checker_floor(check_texels=32, checks=8, tile_m=1.25, half_m=20.0) -> Scene:
    """A 40 x 40 m floor at y = 0 of 230 / 25 grey checks, tile_m / checks = 15.6 cm each."""
    size = check_texels * checks
    on = ((np.arange(size)[:, None] // check_texels + np.arange(size)[None] // check_texels) % 2).astype(bool)
    texture = np.where(on[..., None], np.uint8(230), np.uint8(25)).repeat(3, -1)
    corners = np.array([[-half_m, 0, -half_m], [half_m, 0, -half_m], [half_m, 0, half_m], [-half_m, 0, half_m]],
                       np.float32)
    return Scene([MeshPart(corners, np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.zeros(3, np.uint8),
                           uv=(corners[:, [0, 2]] / tile_m).astype(np.float32), texture=texture)], path="checker")


def band_report(scene: Scene, views, reference: np.ndarray, **settings) -> dict:
    """{(near, far): (PSNR dB, our mean 7x7 local std, the reference's)} over hit pixels 3 px inside."""
    with create_renderer("raycast", scene, **settings) as renderer:
        rgb, depth = renderer.render(views)
    ours, theirs = local_std(rgb), local_std(reference)
    return {band: (psnr_db(rgb[mask], reference[mask]), ours[mask].mean(), theirs[mask].mean())
            for band, mask in band_masks(depth, interior(depth > 0, 3)).items() if mask.sum() >= 200}


def assert_close_to_reference(report: dict, min_psnr_db: float):
    for (near, far), (psnr, ours, theirs) in report.items():
        assert psnr >= min_psnr_db, f"{near}-{far} m: PSNR {psnr:.1f} dB"
        if near >= 4.0:  # local contrast within 1.5x of the reference's (1 grey level of slack near 0)
            assert theirs / 1.5 - 1.0 <= ours <= 1.5 * theirs + 1.0, f"{near}-{far} m: std {ours:.1f} vs {theirs:.1f}"


@pytest.mark.slow
def test_checker_floor_matches_mipmapped_opengl_in_every_distance_band():
    floor = checker_floor()
    views = [View([0.0, 1.25, 0.0], rotation_y(yaw), CAMERA) for yaw in (0.0, 0.4, 1.1, 2.0)]
    views.append(View([3.0, 1.25, 2.0], rotation_y(0.3) @ rotation_x(-0.3), CAMERA))
    reference = render_reference(scene_from_parts(floor), views)
    report = band_report(floor, views, reference)
    assert len(report) == 4
    assert_close_to_reference(report, 30.0)
    aliased = band_report(floor, views, reference, texture_lod=False)
    assert min(psnr for psnr, _, _ in aliased.values()) < 15.0  # the test tells aliasing apart
    assert aliased[(8.0, np.inf)][1] > 20 * aliased[(8.0, np.inf)][2] + 20


@pytest.mark.slow
def test_demo_house_matches_mipmapped_opengl_in_every_distance_band(scene_demo):
    from dataforge.synthetic import make_house

    scenes_root, _ = scene_demo
    house = load_scene(scenes_root / "demo" / "house_0" / "house_0.glb")
    views = [agent_view(Pose([room.centre[0], 0.0, room.centre[1]], 0.7 * k + turn), CAMERA, 1.25)
             for k, room in enumerate(make_house(0).rooms) for turn in (0.0, 1.6, 3.2)]
    report = band_report(house, views, render_reference(scene_from_parts(house), views))
    assert len(report) >= 3
    assert_close_to_reference(report, 40.0)


@pytest.mark.slow
def test_glb_with_node_transforms_and_samplers_matches_opengl(tex_transformed_glb):
    """The reference places the nodes itself (pyrender's walk of trimesh's scene graph) and is given the
    samplers written into the file; dataforge reads both from the file."""
    from dataforge.gltf_samplers import TextureSampler

    path, _ = tex_transformed_glb
    scene = load_scene(path)
    views = [View([x, 1.25, z], rotation_y(yaw) @ rotation_x(pitch), CAMERA)
             for x, z, yaw, pitch in [(0, 0, 0, 0), (0, 0, 0.5, -0.2), (0, 0, -0.6, 0), (1, 1, 0.2, -0.4),
                                      (-1, 2, -0.3, 0.1), (0, -1, -1.0, 0)]]
    samplers = {"wall": TextureSampler("nearest", "linear_mipmap_nearest", "mirrored_repeat", "clamp_to_edge"),
                "panel": TextureSampler("linear", "nearest_mipmap_linear")}
    reference = render_reference(scene_from_file(path, samplers), views)
    with create_renderer("raycast", scene) as renderer:
        _, depth = renderer.render(views)
    assert ((depth > 0) == (reference.sum(-1) > 0)).mean() > 0.999  # the same geometry, placed the same way
    report = band_report(scene, views, reference)
    assert len(report) == 4
    assert_close_to_reference(report, 27.0)
