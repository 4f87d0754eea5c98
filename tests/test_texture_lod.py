"""Texture level of detail as OpenGL does it: mip pyramids, level selection from ray cones, trilinear and the
other glTF sampler filters and wraps; and supersampling. Scenes are built from plain arrays so every expected
colour and level comes from the geometry."""
import math

import numpy as np
import pytest

from dataforge.errors import InputError
from dataforge.geometry import Camera, View, rotation_x
from dataforge.gltf_samplers import TextureSampler
from dataforge.render import create_renderer
from dataforge.render.shading import RayCones, SceneColors
from dataforge.render.texture_filter import MipTexture, lod_slots, mip_pyramid, sample_texture
from dataforge.scenes import MeshPart, Scene

# One-texel black and white checks: every level above 0 is their mean grey.
FINE_CHECKER = np.where((np.add.outer(np.arange(256), np.arange(256)) % 2 == 0)[..., None], 255, 0).repeat(
    3, -1).astype(np.uint8)


def wall(texture, distance=2.0, size=2.0, uv_repeats=1.0) -> Scene:
    """A size x size m wall at z = -distance facing +Z, centred on the eye of ``front``, uv 0..uv_repeats."""
    h = size / 2
    corners = np.array([[-h, 1.5 - h, -distance], [h, 1.5 - h, -distance], [h, 1.5 + h, -distance],
                        [-h, 1.5 + h, -distance]], np.float32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32) * uv_repeats
    return Scene([MeshPart(corners, np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.zeros(3, np.uint8), uv=uv,
                           texture=texture)])


def front(pixels=128) -> View:
    return View([0.0, 1.5, 0.0], np.eye(3), Camera(pixels, pixels, 90.0))


def test_mip_pyramid_halves_with_a_box_filter_down_to_one_texel_and_is_built_once():
    texture = np.random.default_rng(0).integers(0, 256, (8, 4, 3)).astype(np.uint8)
    levels = mip_pyramid(texture)
    assert [level.shape for level in levels] == [(8, 4, 3), (4, 2, 3), (2, 1, 3), (1, 1, 3)]
    assert levels[0] is texture
    box = texture.astype(float).reshape(4, 2, 2, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(levels[1], box, atol=0.5 + 1e-9)
    assert mip_pyramid(texture)[1] is levels[1]  # cached with the texture array


def test_trilinear_blends_bilinear_samples_of_the_two_nearest_levels():
    texture = np.random.default_rng(1).integers(0, 256, (32, 32, 3)).astype(np.uint8)
    mip = MipTexture(texture)
    uv = np.random.default_rng(2).random((500, 2)).astype(np.float32)
    weight = np.full(500, 0.25, np.float32)
    mixed = mip.sample_slot(3, uv, weight)  # slot 3: level 2, blended towards level 3
    expected = 0.75 * sample_texture(mip.levels[2], uv).astype(float) + 0.25 * sample_texture(mip.levels[3], uv)
    assert np.abs(mixed - expected).max() <= 1.0


@pytest.mark.parametrize("min_filter, mag_filter, lods, slots, weights", [
    # levels floor(lod) and floor(lod) + 1, clamped to the pyramid (top level 5)
    ("linear_mipmap_linear", "linear", [-2.0, 0.0, 0.25, 2.5, 7.0], [1, 1, 1, 3, 6], [0, 0, 0.25, 0.5, 0]),
    # level ceil(lod + 1/2) - 1; with linear magnification, lod up to 0.5 magnifies
    ("nearest_mipmap_nearest", "linear", [0.4, 0.6, 1.5, 1.6], [0, 2, 2, 3], [0, 0, 0, 0]),
    ("linear_mipmap_nearest", "nearest", [-1.0, 0.2, 1.6], [0, 1, 3], [0, 0, 0]),
    ("linear", "linear", [-1.0, 3.0], [1, 1], [0, 0]),  # no mipmaps: level 0
])
def test_level_selection_follows_opengl(min_filter, mag_filter, lods, slots, weights):
    mip = MipTexture(np.zeros((32, 32, 3), np.uint8), TextureSampler(mag_filter, min_filter))
    slot, weight = lod_slots(np.array(lods, np.float32), np.float32(mip.top), mip.nearest_levels,
                             np.float32(mip.magnify_below), mip.split_magnified)
    assert slot.tolist() == slots
    np.testing.assert_allclose(weight, weights, atol=1e-6)


@pytest.mark.parametrize("wrap, expected", [("repeat", [3, 0, 3, 0]), ("clamp_to_edge", [0, 0, 3, 3]),
                                            ("mirrored_repeat", [0, 0, 3, 3])])
def test_wrap_modes(wrap, expected):
    """A 1 x 4 texture with texel values 0..3, read nearest at u = -0.1, 0.1, 0.9, 1.1."""
    texture = np.zeros((1, 4, 3), np.uint8)
    texture[0, :, 0] = [0, 1, 2, 3]
    uv = np.array([[-0.1, 0.5], [0.1, 0.5], [0.9, 0.5], [1.1, 0.5]], np.float32)
    assert sample_texture(texture, uv, "nearest", wrap, wrap)[:, 0].tolist() == expected


def test_a_wall_facing_the_camera_gets_log2_of_its_texels_per_pixel_and_one_more_level_at_60_degrees():
    """2 m wall, 2 m away, 256 texels across, 128 px at HFOV 90: a pixel steps 2 * 2 / 128 m = 4 texels on it
    (everywhere on a wall parallel to the image). A ray 60 degrees off the normal has twice the footprint."""
    colors = SceneColors(wall(FINE_CHECKER))
    _, directions = front().world_rays()
    rays = directions.reshape(-1, 3)[[0, 5000, 8256, 16383]]  # z-scaled: t is the z-depth, 2 m
    lod = colors._lod(np.array([0, 1, 0, 1]), RayCones(np.full(4, 2.0, np.float32), rays, 1.0 / front().camera.focal))
    np.testing.assert_allclose(lod, 2.0, atol=1e-5)
    angle = math.radians(60)
    unit = np.array([[0.0, 0.0, -1.0], [math.sin(angle), 0.0, -math.cos(angle)]], np.float32)
    square, oblique = colors._lod(np.array([0, 0]), RayCones(np.ones(2, np.float32), unit, 0.01))
    assert oblique - square == pytest.approx(1.0, abs=1e-5)


def test_a_one_texel_checker_at_four_texels_per_pixel_renders_its_mean_grey_not_aliases():
    scene = wall(FINE_CHECKER, distance=2.1)  # 4.2 texels per pixel: level 2.07
    with create_renderer("raycast", scene) as renderer:
        rgb, _ = renderer.render([front()])
    with create_renderer("raycast", scene, texture_lod=False) as renderer:
        aliased, _ = renderer.render([front()])
    inner = (slice(None), slice(40, 88), slice(40, 88))  # the wall spans pixels 34..94
    assert np.abs(rgb[inner].astype(int) - 128).max() <= 1
    assert aliased[inner].std() > 30  # full-resolution samples land on black, white and blends of them


@pytest.mark.parametrize("backend", ["raycast", "pybullet", "gl"])
@pytest.mark.parametrize("k", [2, 3])
def test_supersampling_box_filters_rgb_and_keeps_the_pixel_centre_depth(backend, k):
    scene = wall(np.random.default_rng(3).integers(0, 256, (64, 64, 3)).astype(np.uint8), size=1.5)
    view = front(48)
    fine = View(view.origin, view.rotation, Camera(48 * k, 48 * k, 90.0))
    with create_renderer(backend, scene) as plain, create_renderer(backend, scene, supersample=k) as smooth:
        rgb, depth = smooth.render([view])
        fine_rgb, _ = plain.render([fine])
        _, plain_depth = plain.render([view])
    expected = fine_rgb.reshape(1, 48, k, 48, k, 3).mean(axis=(2, 4))
    assert np.abs(rgb - expected).max() <= 0.5 + 1e-6
    np.testing.assert_array_equal(depth, plain_depth)


@pytest.mark.parametrize("backend, settings, field", [
    *((backend, {"supersample": value}, "renderer.settings.supersample") for backend in ("raycast", "pybullet", "gl")
      for value in (0, "2", True)),
    ("raycast", {"texture_lod": "yes"}, "renderer.settings.texture_lod")])
def test_bad_texture_settings_name_the_field(backend, settings, field):
    with pytest.raises(InputError) as err:
        create_renderer(backend, wall(FINE_CHECKER), **settings)
    assert err.value.field == field
