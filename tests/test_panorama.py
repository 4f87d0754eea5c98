"""Cubemap faces and equirect panoramas against an analytic box-room renderer and py360convert."""
import math
from pathlib import Path

import numpy as np
import py360convert
import pytest

from dataforge import panorama
from dataforge.geometry import Pose, forward_vector, yaw_of_direction
from dataforge.panorama import CUBE_FACES, FACE_NAMES

SENSOR_HEIGHT = 1.25
POSE = Pose([0.5, 0.0, 0.3], 0.6)  # yawed, so a forgotten pose.yaw cannot pass
PY360_KEYS = {"left": "L", "front": "F", "right": "R", "back": "B", "up": "U", "down": "D"}
RED, GREEN, BLUE = (255, 0, 0), (0, 255, 0), (0, 0, 255)
YELLOW, CYAN, MAGENTA = (255, 255, 0), (0, 255, 255), (255, 0, 255)


class BoxRoom:
    """Stand-in renderer: the inside of an axis-aligned room, walls coloured by a smooth function of the hit
    point, plus flat-coloured axis-aligned box markers ``(centre, size, rgb)``."""

    name = "box-room"

    def __init__(self, markers=(), lo=(-4.0, 0.0, -5.0), hi=(4.0, 3.0, 5.0)):
        self.markers = [(np.asarray(c, float) - s / 2, np.asarray(c, float) + s / 2, rgb) for c, s, rgb in markers]
        self.lo, self.hi = np.asarray(lo), np.asarray(hi)

    def cast_rays(self, origins, directions):
        shape = directions.shape[:-1]
        o = np.asarray(origins, np.float64).reshape(-1, 3)
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        with np.errstate(divide="ignore"):
            inv = 1.0 / d
        t = np.min(np.maximum((self.lo - o) * inv, (self.hi - o) * inv), axis=1)  # leaving the room
        p = o + t[:, None] * d
        rgb = 128 + 100 * np.sin(p @ np.array([[0.9, 0.3, -0.5], [0.2, -0.7, 0.6], [0.5, 0.4, 0.8]]) + [0, 1, 2])
        for lo, hi, colour in self.markers:
            t1, t2 = (lo - o) * inv, (hi - o) * inv
            near, far = np.minimum(t1, t2).max(axis=1), np.maximum(t1, t2).min(axis=1)
            inside = (near <= far) & (near > 0) & (near < t)
            t[inside], rgb[inside] = near[inside], colour
        return np.rint(rgb).astype(np.uint8).reshape(shape + (3,)), t.astype(np.float32).reshape(shape)

    def render(self, views):
        hits = [self.cast_rays(*view.world_rays()) for view in views]
        return np.stack([rgb for rgb, _ in hits]), np.stack([t for _, t in hits])

    def close(self):
        pass


class FacesOnly:
    """A renderer without ``cast_rays``."""

    name = "faces-only"

    def __init__(self, renderer):
        self.render, self.close = renderer.render, renderer.close


def marker_at(yaw_offset, colour, elevation=0.0, distance=2.5, size=0.4):
    """A marker ``yaw_offset`` radians left of the agent's heading, ``elevation`` radians above the sensor."""
    horizontal = forward_vector(POSE.yaw + yaw_offset) * math.cos(elevation)
    centre = POSE.position + [0.0, SENSOR_HEIGHT, 0.0] + distance * (horizontal + [0, math.sin(elevation), 0])
    return centre, size, colour


def columns_of(face, colour):
    return np.nonzero(np.all(face == colour, axis=-1))[1]


def test_equirect_pixel_centres_have_the_documented_longitude_and_latitude():
    height, width = 6, 12
    dirs = panorama.equirect_directions(height, width)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0, atol=1e-6)
    lon = 2 * math.pi * (np.arange(width) + 0.5) / width - math.pi
    lat = math.pi / 2 - math.pi * (np.arange(height) + 0.5) / height
    np.testing.assert_allclose(np.arcsin(dirs[:, 0, 1]), lat, atol=1e-6)
    # longitude is positive to the right: the yaw that faces a column is minus its longitude
    np.testing.assert_allclose([yaw_of_direction(d) for d in dirs[2]], -lon, atol=1e-6)


def test_equirect_rays_start_at_the_sensor_and_centre_on_the_heading():
    origins, dirs = panorama.equirect_rays(POSE, 64, 128, SENSOR_HEIGHT)
    np.testing.assert_allclose(origins[10, 20], POSE.position + [0, SENSOR_HEIGHT, 0], atol=1e-6)
    centre = dirs[31:33, 63:65].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(centre / np.linalg.norm(centre), POSE.heading, atol=1e-6)


def test_cubemap_views_turn_left_front_right_back_and_pitch_up_down():
    views = panorama.cubemap_views(POSE, 32, SENSOR_HEIGHT, CUBE_FACES)
    optical_axes = [-view.rotation[:, 2] for view in views]
    expected = [forward_vector(POSE.yaw + offset) for offset in (math.pi / 2, 0, -math.pi / 2, math.pi)]
    np.testing.assert_allclose(optical_axes, expected + [[0, 1, 0], [0, -1, 0]], atol=1e-12)
    for view in views:
        np.testing.assert_allclose(view.origin, POSE.position + [0, SENSOR_HEIGHT, 0])
        assert (view.camera.width, view.camera.height, view.camera.hfov_deg) == (32, 32, 90.0)
    # the up face's top edge is towards the back, the down face's top edge towards the front
    np.testing.assert_allclose(views[4].rotation[:, 1], -POSE.heading, atol=1e-12)
    np.testing.assert_allclose(views[5].rotation[:, 1], POSE.heading, atol=1e-12)


def test_markers_appear_in_the_face_that_looks_at_them():
    colours = {"left": RED, "front": YELLOW, "right": GREEN, "back": BLUE, "up": CYAN, "down": MAGENTA}
    room = BoxRoom([marker_at(math.pi / 2, RED), marker_at(0.0, YELLOW), marker_at(-math.pi / 2, GREEN),
                    marker_at(math.pi, BLUE), marker_at(0.0, CYAN, elevation=1.2, distance=1.5, size=0.2),
                    marker_at(0.0, MAGENTA, elevation=-1.2, distance=1.2, size=0.2)])
    rgb, _ = panorama.render_cubemap(room, POSE, 48, SENSOR_HEIGHT, CUBE_FACES)
    for face, name in zip(rgb, CUBE_FACES):
        seen = {other for other, colour in colours.items() if np.all(face == colour, axis=-1).any()}
        assert seen == {name}
    rows_up = np.nonzero(np.all(rgb[4] == CYAN, axis=-1))[0]
    rows_down = np.nonzero(np.all(rgb[5] == MAGENTA, axis=-1))[0]
    assert rows_up.min() > 24 and rows_down.max() < 24  # both lean towards the front face


@pytest.mark.parametrize("left_face, right_face", [("left", "front"), ("front", "right"), ("right", "back"),
                                                   ("back", "left")])
def test_faces_are_not_mirrored(left_face, right_face):
    # a marker on the seam shows at the right edge of the face on the left and the left edge of the next one
    seam = dict(zip(FACE_NAMES, (math.pi / 2, 0.0, -math.pi / 2, math.pi)))[left_face] - math.pi / 4
    rgb, _ = panorama.render_cubemap(BoxRoom([marker_at(seam, RED)]), POSE, 48, SENSOR_HEIGHT,
                                     (left_face, right_face))
    on_left, on_right = columns_of(rgb[0], RED), columns_of(rgb[1], RED)
    assert on_left.max() == 47 and on_left.min() > 24
    assert on_right.min() == 0 and on_right.max() < 24


def test_zdepth_to_range_matches_ray_cast_range():
    room = BoxRoom()
    view = panorama.cubemap_views(POSE, 40, SENSOR_HEIGHT, ("front",))[0]
    _, zdepth = room.render([view])
    origins, dirs = view.world_rays()
    _, distance = room.cast_rays(origins, dirs / np.linalg.norm(dirs, axis=-1, keepdims=True))
    np.testing.assert_allclose(panorama.zdepth_to_range(zdepth[0]), distance, rtol=1e-5)
    np.testing.assert_allclose(panorama.range_to_zdepth(distance), zdepth[0], rtol=1e-5)


def test_rendered_faces_match_the_faces_of_our_raycast_equirect():
    # Exact faces against faces resampled (bilinearly) from a finer ray-cast equirect of the same room: they
    # differ only by interpolation, well under a level on average; ranges agree to 0.1 % but at wall corners.
    room, size = BoxRoom(), 64
    rgb_eq, range_eq = panorama.render_equirect(room, POSE, 512, 1024, SENSOR_HEIGHT)
    rgb_faces, zdepth_faces = panorama.render_cubemap(room, POSE, size, SENSOR_HEIGHT, CUBE_FACES)
    ours_rgb = panorama.equirect_to_faces(rgb_eq, size, CUBE_FACES)
    ours_range = panorama.equirect_to_faces(range_eq, size, CUBE_FACES, interpolation="linear")
    ref_rgb = py360convert.e2c(rgb_eq, size, cube_format="dict")
    ref_range = py360convert.e2c(range_eq, size, cube_format="dict")
    for i, name in enumerate(CUBE_FACES):
        range_faces = panorama.zdepth_to_range(zdepth_faces[i])
        diff = np.abs(rgb_faces[i].astype(int) - ours_rgb[i])
        assert diff.mean() < 0.3 and np.percentile(diff, 99) <= 1 and diff.max() <= 4, name
        rel = np.abs(range_faces / ours_range[i] - 1)
        assert np.percentile(rel, 99) < 1e-3 and rel.max() < 0.01, name
        # py360convert puts its face pixel centres on the face edges (ours sit half a pixel in, like the
        # renderer's), so it samples up to half a face pixel (0.45 degrees here) away from us: walls change
        # ~5 levels per face pixel, and range by tan(incidence) * 0.45 degrees, i.e. up to ~1.5 %.
        diff = np.abs(rgb_faces[i].astype(int) - ref_rgb[PY360_KEYS[name]])
        assert diff.mean() < 2.0 and np.percentile(diff, 99) <= 6, name
        rel = np.abs(range_faces / ref_range[PY360_KEYS[name]] - 1)
        assert np.median(rel) < 0.01 and np.percentile(rel, 99) < 0.02, name


def test_equirect_to_faces_matches_py360convert_e2c():
    # Same input, so only the half-pixel difference in where face pixels sit remains (see above); the largest
    # differences are at wall corners, where colour and range have kinks.
    rgb_eq, range_eq = panorama.render_equirect(BoxRoom(), POSE, 256, 512, SENSOR_HEIGHT)
    ours_rgb = panorama.equirect_to_faces(rgb_eq, 64, CUBE_FACES)
    ours_range = panorama.equirect_to_faces(range_eq, 64, CUBE_FACES, interpolation="linear")
    ref_rgb = py360convert.e2c(rgb_eq, 64, cube_format="dict")
    ref_range = py360convert.e2c(range_eq, 64, cube_format="dict")
    for i, name in enumerate(CUBE_FACES):
        diff = np.abs(ours_rgb[i].astype(int) - ref_rgb[PY360_KEYS[name]])
        assert diff.mean() < 2.0 and diff.max() <= 12, name
        np.testing.assert_allclose(ours_range[i], ref_range[PY360_KEYS[name]], rtol=0.02, err_msg=name)


def test_equirect_to_faces_keeps_dtype_and_face_order():
    rgb_eq, range_eq = panorama.render_equirect(BoxRoom(), POSE, 128, 256, SENSOR_HEIGHT)
    rgb = panorama.equirect_to_faces(rgb_eq, 32)
    depth = panorama.equirect_to_faces(range_eq, 32, ("back", "front"))
    assert rgb.shape == (4, 32, 32, 3) and rgb.dtype == np.uint8
    assert depth.shape == (2, 32, 32) and depth.dtype == np.float32
    # nearest sampling: every depth value is one the equirect holds
    assert np.isin(depth, range_eq).all()
    np.testing.assert_array_equal(depth[1], panorama.equirect_to_faces(range_eq, 32, ("front",))[0])


def test_faces_to_equirect_inverts_equirect_to_faces():
    rgb_eq, range_eq = panorama.render_equirect(BoxRoom([marker_at(0.3, RED)]), POSE, 256, 512, SENSOR_HEIGHT)
    size = math.ceil(512 / math.pi)
    rgb = panorama.faces_to_equirect(panorama.equirect_to_faces(rgb_eq, size, CUBE_FACES), 256, 512)
    distance = panorama.faces_to_equirect(panorama.equirect_to_faces(range_eq, size, CUBE_FACES), 256, 512)
    diff = np.abs(rgb.astype(int) - rgb_eq)
    assert diff.mean() < 0.3 and np.percentile(diff, 99) <= 2  # two bilinear resamplings, worst at marker edges
    rel = np.abs(distance / range_eq - 1)
    assert np.median(rel) < 1e-4 and np.percentile(rel, 99) < 0.002


def test_faces_to_equirect_accepts_faces_in_any_order():
    rgb_eq, _ = panorama.render_equirect(BoxRoom(), POSE, 64, 128, SENSOR_HEIGHT)
    order = ("up", "back", "left", "down", "front", "right")
    faces = panorama.equirect_to_faces(rgb_eq, 32, CUBE_FACES)
    shuffled = faces[[CUBE_FACES.index(name) for name in order]]
    np.testing.assert_array_equal(panorama.faces_to_equirect(shuffled, 64, 128, order),
                                  panorama.faces_to_equirect(faces, 64, 128))


def test_render_equirect_without_cast_rays_resamples_the_six_faces():
    room = BoxRoom([marker_at(-0.4, GREEN), marker_at(2.5, RED)])
    direct_rgb, direct_range = panorama.render_equirect(room, POSE, 128, 256, SENSOR_HEIGHT)
    rgb, distance = panorama.render_equirect(FacesOnly(room), POSE, 128, 256, SENSOR_HEIGHT)
    assert rgb.shape == (128, 256, 3) and distance.shape == (128, 256) and distance.dtype == np.float32
    diff = np.abs(rgb.astype(int) - direct_rgb)
    assert diff.mean() < 0.6 and np.percentile(diff, 99) <= 3
    rel = np.abs(distance / direct_range - 1)
    assert np.median(rel) < 0.005 and np.percentile(rel, 95) < 0.02


def test_bad_arguments_raise_value_error():
    with pytest.raises(ValueError, match="faces"):
        panorama.cubemap_views(POSE, 32, SENSOR_HEIGHT, ("front", "sideways"))
    with pytest.raises(ValueError, match="face_size"):
        panorama.cubemap_views(POSE, 0, SENSOR_HEIGHT)
    with pytest.raises(ValueError, match="six faces"):
        panorama.faces_to_equirect(np.zeros((4, 8, 8, 3), np.uint8), 16, 32, FACE_NAMES)
    with pytest.raises(ValueError, match="square"):
        panorama.faces_to_equirect(np.zeros((6, 8, 9, 3), np.uint8), 16, 32)
    with pytest.raises(ValueError, match="interpolation"):
        panorama.equirect_to_faces(np.zeros((16, 32), np.float32), 8, interpolation="cubic")
    with pytest.raises(ValueError, match="dtype"):
        panorama.equirect_to_faces(np.zeros((16, 32), bool), 8)


@pytest.mark.slow
def test_our_equirect_projected_to_faces_agrees_with_the_ray_cast_faces(scene_demo):
    """The default equirect height, ceil(pi x face_size), is no coarser than any face pixel on the horizon
    (pi / height radians against a face's 1 / face_size at its edge midpoints); projected onto the faces
    (py360convert e2p, on the faces' own pixel grid) it agrees with them within 10/255 on >= 97% of the pixels
    of the demo house at 224 px (measured 98.4%; 2 x face_size, the faces' mean angle per pixel: 95.4%)."""
    from dataforge.recipe import load_recipe
    from dataforge.render import create_renderer
    from dataforge.scenes import load_scene
    from dataforge.synthetic import make_house

    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml")
    size, height = recipe.panorama.face_size, recipe.panorama.equirect_height
    assert (size, height) == (224, 704)
    scenes_root, _ = scene_demo
    # e2p puts its pixels on linspace(-x_max, x_max): this x_max gives our faces' pixel centres.
    fov_deg = math.degrees(2 * math.atan((size - 1) / size))
    yaws = {"left": -90, "front": 0, "right": 90, "back": 180}  # e2p's u_deg: + is to the right
    agree = []
    with create_renderer("raycast", load_scene(scenes_root / "demo" / "house_0" / "house_0.glb")) as renderer:
        for k, room in enumerate(make_house(0).rooms):
            pose = Pose([room.centre[0], 0.0, room.centre[1]], 0.7 * k)
            faces, _ = panorama.render_cubemap(renderer, pose, size, SENSOR_HEIGHT)
            equirect, _ = panorama.render_equirect(renderer, pose, height, 2 * height, SENSOR_HEIGHT)
            for face, name in zip(faces, FACE_NAMES):
                projected = py360convert.e2p(equirect, fov_deg, yaws[name], 0, (size, size), mode="bilinear")
                agree.append((np.abs(projected.astype(int) - face).max(axis=-1) <= 10).mean())
    assert np.mean(agree) >= 0.97
