"""Renderer backends against analytic scenes, each other, and the registry.

Scenes are built here from plain arrays (quads and boxes), so every expected depth and colour is computed
from geometry, not read back from a renderer.
"""
import math
import multiprocessing
import textwrap

import numpy as np
import pybullet
import pytest

from dataforge.errors import InputError
from dataforge.geometry import Camera, View, rotation_x, rotation_y
from dataforge.render import (RayCaster, Renderer, available_renderers, check_renderer_settings, create_renderer,
                              register_renderer)
from dataforge.render import pybullet_backend
from dataforge.render.texture_filter import sample_texture
from dataforge.scenes import MeshPart, Scene

BACKENDS = ["raycast", "pybullet", "gl"]
ROOM_LO, ROOM_HI = np.array([-3.0, 0.0, -4.0]), np.array([2.5, 2.8, 3.0])
# One flat colour per wall, indexed 2 * axis + (1 if the wall is at the high side of that axis).
WALL_COLORS = np.array([[200, 40, 40], [40, 200, 40], [40, 40, 200],
                        [200, 200, 40], [40, 200, 200], [200, 40, 200]], np.uint8)
CAMERA = Camera(96, 72, 90.0)


def quad(corners, color=(128, 128, 128), **colouring) -> MeshPart:
    """A MeshPart of the two triangles 0-1-2 and 0-2-3 over 4 corners."""
    return MeshPart(np.asarray(corners, np.float32), np.array([[0, 1, 2], [0, 2, 3]], np.int32),
                    np.array(color, np.uint8), **colouring)


def box_room(lo=ROOM_LO, hi=ROOM_HI) -> Scene:
    """The inside of an axis-aligned room, one flat-coloured part per wall."""
    parts = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for high, plane in enumerate((lo[axis], hi[axis])):
            corners = np.zeros((4, 3))
            corners[:, axis] = plane
            corners[:, u] = [lo[u], hi[u], hi[u], lo[u]]
            corners[:, v] = [lo[v], lo[v], hi[v], hi[v]]
            parts.append(quad(corners, WALL_COLORS[2 * axis + high], name=f"wall{2 * axis + high}"))
    return Scene(parts, path="box-room")


def analytic_room(view: View, lo=ROOM_LO, hi=ROOM_HI):
    """Exact z-depth (H, W) of the room's walls seen from ``view``, the wall index hit, and the gap between the
    nearest and second-nearest wall (small near the room's edges)."""
    origins, directions = view.world_rays()
    d = directions.astype(np.float64)
    with np.errstate(divide="ignore"):
        t = np.where(d > 0, (hi - view.origin) / d, (lo - view.origin) / d)
    t = np.where(np.isfinite(t), t, np.inf)
    order = np.sort(t, axis=-1)
    axis = np.argmin(t, axis=-1)
    wall = 2 * axis + (np.take_along_axis(d, axis[..., None], -1)[..., 0] > 0)
    return order[..., 0], wall, order[..., 1] - order[..., 0]


ROOM_VIEWS = [
    View([0.3, 1.4, -0.2], rotation_y(0.0), CAMERA),
    View([0.3, 1.4, -0.2], rotation_y(2.1) @ rotation_x(-0.4), CAMERA),
    View([-1.7, 0.9, 1.6], rotation_y(-0.8) @ rotation_x(0.5), CAMERA),
    View([1.2, 2.0, -3.1], rotation_y(math.pi), CAMERA),  # close to the -Z wall, looking away from it
]


@pytest.fixture(scope="module", params=BACKENDS)
def room_renderer(request):
    with create_renderer(request.param, box_room()) as renderer:
        yield renderer


def test_box_room_depth_matches_analytic_z_depth(room_renderer):
    rgb, depth = room_renderer.render(ROOM_VIEWS)
    assert rgb.shape == (len(ROOM_VIEWS), 72, 96, 3) and rgb.dtype == np.uint8
    assert depth.shape == (len(ROOM_VIEWS), 72, 96) and depth.dtype == np.float32
    for view, d in zip(ROOM_VIEWS, depth):
        expected, _, _ = analytic_room(view)
        assert d[36, 48] == pytest.approx(expected[36, 48], rel=0.01)
        grid = np.ix_(np.arange(2, 72, 7), np.arange(1, 96, 8))  # corners to centre, all off-axis
        np.testing.assert_allclose(d[grid], expected[grid], rtol=0.01)



def test_a_large_batch_shows_every_pixel_where_its_own_ray_lands(room_renderer):
    """320x240 views, 76,800 rays each: the raycast backend casts a batch in chunks that do not line up with
    the views, and every chunk's hits must come back to their own pixels."""
    camera = Camera(320, 240, 90.0)
    views = [View(view.origin, view.rotation, camera) for view in ROOM_VIEWS]
    rgb, depth = room_renderer.render(views)
    for view, image, d in zip(views, rgb, depth):
        expected, wall, gap = analytic_room(view)
        clear = gap > 0.05
        np.testing.assert_array_equal(image[clear], WALL_COLORS[wall[clear]])
        np.testing.assert_allclose(d[clear], expected[clear], rtol=0.01)

def test_first_view_sees_the_far_wall_at_its_distance(room_renderer):
    """The camera at z=-0.2 looking down -Z faces the wall at z=-4: the centre pixels are 3.8 m deep."""
    _, depth = room_renderer.render(ROOM_VIEWS[:1])
    assert depth[0, 35:37, 47:49] == pytest.approx(np.full((2, 2), 3.8), rel=1e-3)


def test_box_room_walls_have_their_flat_colour_in_the_right_place(room_renderer):
    """Colour is unlit (exactly the wall colour, however the wall is tilted) and the image is not mirrored or
    flipped: every pixel shows the wall the analytic ray through that pixel hits."""
    rgb, _ = room_renderer.render(ROOM_VIEWS)
    for view, image in zip(ROOM_VIEWS, rgb):
        _, wall, gap = analytic_room(view)
        clear = gap > 0.05  # a few pixels at the room's edges may go either way
        np.testing.assert_array_equal(image[clear], WALL_COLORS[wall[clear]])


def test_renders_are_unlit_whatever_the_surface_angle():
    """One flat grey floor seen at grazing and steep angles keeps exactly its colour everywhere."""
    floor = Scene([quad([[-50, 0, -50], [50, 0, -50], [50, 0, 50], [-50, 0, 50]], (90, 150, 210))])
    views = [View([0.1, 1.5, 0.2], rotation_y(yaw) @ rotation_x(pitch), CAMERA)
             for yaw, pitch in [(0.0, -0.1), (1.0, -0.7), (2.5, -1.4)]]
    for backend in BACKENDS:
        with create_renderer(backend, floor) as renderer:
            rgb, depth = renderer.render(views)
        hit = depth > 0
        assert hit.mean() > 0.4
        np.testing.assert_array_equal(rgb[hit], np.broadcast_to([90, 150, 210], rgb[hit].shape))
        np.testing.assert_array_equal(rgb[~hit], 0)


# 4 x 4 blocks of 8 x 8 texels, every block a different colour; block (row 0, col 0) is the image's top-left.
BLOCK_COLORS = np.array([[(40 + 60 * c, 40 + 60 * r, 250 - 35 * (r + c)) for c in range(4)] for r in range(4)],
                        np.uint8)
CHECKER = np.repeat(np.repeat(BLOCK_COLORS, 8, axis=0), 8, axis=1)


def textured_wall(uv_lo, uv_hi) -> Scene:
    """A 2 x 2 m wall at z = -2 centred on the view axis of ``FRONT``, uv from ``uv_lo`` (bottom-left corner)
    to ``uv_hi`` (top-right corner)."""
    (u0, v0), (u1, v1) = uv_lo, uv_hi
    uv = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], np.float32)
    return Scene([quad([[-1, 0.5, -2], [1, 0.5, -2], [1, 2.5, -2], [-1, 2.5, -2]], uv=uv, texture=CHECKER)])


FRONT = View([0.0, 1.5, 0.0], np.eye(3), Camera(128, 128, 90.0))


def expected_block_colour(row: int, col: int, uv_lo, uv_hi) -> np.ndarray:
    """Colour at pixel (row, col) of ``FRONT`` looking at ``textured_wall``: the wall spans pixels 32..96."""
    s = (col + 0.5 - 32) / 64  # 0 at the wall's left edge, 1 at its right
    t = 1 - (row + 0.5 - 32) / 64  # 0 at the bottom edge
    u = uv_lo[0] + s * (uv_hi[0] - uv_lo[0])
    v = uv_lo[1] + t * (uv_hi[1] - uv_lo[1])
    block_col = int(math.floor((u % 1) * 4))
    block_row = 3 - int(math.floor((v % 1) * 4))  # v = 0 is the bottom of the image
    return BLOCK_COLORS[block_row, block_col]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("uv_lo, uv_hi", [((0, 0), (1, 1)), ((0, 0), (2, 2)), ((-1.0, -0.5), (1.0, 1.5))],
                         ids=["unit", "repeat", "negative-uv"])
def test_texture_colours_at_known_pixels(backend, uv_lo, uv_hi):
    with create_renderer(backend, textured_wall(uv_lo, uv_hi)) as renderer:
        rgb, depth = renderer.render([FRONT])
    # Pixels at block centres, where bilinear (raycast) and nearest (pybullet) filtering agree exactly.
    blocks_per_side = 4 * (uv_hi[0] - uv_lo[0])
    centres = [int(32 + 64 * (k + 0.5) / blocks_per_side) for k in range(int(blocks_per_side))]
    for row in centres:
        for col in centres:
            np.testing.assert_array_equal(rgb[0, row, col], expected_block_colour(row, col, uv_lo, uv_hi),
                                          err_msg=f"pixel ({row}, {col})")
    assert depth[0, 33:95, 33:95] == pytest.approx(np.full((62, 62), 2.0), rel=1e-3)
    assert (depth[0, :30] == 0).all() and (rgb[0, :30] == 0).all()


def test_texture_sampling_is_bilinear_between_texel_centres_and_wraps():
    """A 1-row texture 0, 80, 160, 240 (red): texel centres at u = 1/8, 3/8, 5/8, 7/8."""
    texture = np.zeros((1, 4, 3), np.uint8)
    texture[0, :, 0] = [0, 80, 160, 240]
    uv = np.array([[0.125, 0.5], [0.5, 0.5], [0.0625, 0.5], [1.0625, 0.5], [-0.9375, 3.2], [0.9375, 0.5]],
                  np.float32)
    red = sample_texture(texture, uv)[:, 0]
    # texel 0's centre | halfway 1-2 | wrapped: 3/4 texel 0 + 1/4 texel 3 (x3) | 1/4 texel 0 + 3/4 texel 3
    np.testing.assert_allclose(red, [0, 120, 60, 60, 60, 180], atol=1)


def test_texture_sampling_puts_v0_at_the_bottom_row():
    texture = np.zeros((2, 1, 3), np.uint8)
    texture[0] = 250  # top row
    texture[1] = 10  # bottom row
    rgb = sample_texture(texture, np.array([[0.5, 0.25], [0.5, 0.75]], np.float32))
    np.testing.assert_array_equal(rgb[:, 0], [10, 250])


@pytest.mark.parametrize("backend", BACKENDS)
def test_vertex_colours_are_interpolated_barycentrically(backend):
    """A triangle with red, green and blue corners; each pixel's colour is the barycentric mix at its hit."""
    corners = np.array([[-1.5, 0.0, -2], [1.5, 0.0, -2], [0.0, 3.0, -2]], np.float32)
    colours = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    part = MeshPart(corners, np.array([[0, 1, 2]], np.int32), np.array([9, 9, 9], np.uint8),
                    vertex_colors=colours)
    with create_renderer(backend, Scene([part])) as renderer:
        rgb, depth = renderer.render([FRONT])
    origins, directions = FRONT.world_rays()
    points = origins + directions * 2.0  # on the plane z = -2
    a, b, c = corners.astype(np.float64)
    matrix = np.stack([b - a, c - a], axis=1)[:2]
    st = np.linalg.solve(matrix, (points[..., :2] - a[:2])[..., None])[..., 0]
    bary = np.concatenate([1 - st.sum(-1, keepdims=True), st], axis=-1)
    inside = (bary > 0.03).all(-1)
    assert inside.sum() > 1000 and (depth[0][inside] > 0).all()
    expected = bary[inside] @ colours.astype(np.float64)
    error = np.abs(rgb[0][inside] - expected)
    # raycast interpolates exactly, gl in float32; pybullet reads a baked atlas of 63 texel steps per triangle
    # side. Beyond that, only the rounding to uint8.
    max_error, mean_error = {"raycast": (0.5 + 1e-6, 0.3), "gl": (1.0, 0.3), "pybullet": (5, 2)}[backend]
    assert error.max() <= max_error and error.mean() <= mean_error


def furnished_room() -> Scene:
    """The box room (walls now textured with a smooth image) plus a vertex-coloured and a flat box."""
    import trimesh

    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:64, 0:64]
    smooth = np.stack([128 + 90 * np.sin(xx / 10), 128 + 90 * np.cos(yy / 13), 128 + 60 * np.sin((xx + yy) / 17)],
                      -1).astype(np.uint8)
    parts = []
    for wall in box_room().parts:
        span = wall.vertices.max(0) - wall.vertices.min(0)
        u_axis, v_axis = np.argsort(span)[1:][::-1]
        uv = np.stack([wall.vertices[:, u_axis], wall.vertices[:, v_axis]], 1) / 3.0
        parts.append(MeshPart(wall.vertices, wall.faces, wall.color, uv=uv.astype(np.float32), texture=smooth))
    cabinet = trimesh.creation.box((0.8, 1.2, 0.6))
    cabinet.apply_translation([-1.5, 0.6, -3.0])
    parts.append(MeshPart(cabinet.vertices.astype(np.float32), cabinet.faces.astype(np.int32), np.zeros(3, np.uint8),
                          vertex_colors=rng.integers(0, 256, (len(cabinet.vertices), 3)).astype(np.uint8)))
    table = trimesh.creation.box((1.0, 0.05, 1.0))
    table.apply_translation([1.0, 0.75, -1.5])
    parts.append(MeshPart(table.vertices.astype(np.float32), table.faces.astype(np.int32),
                          np.array([120, 80, 40], np.uint8)))
    return Scene(parts, path="furnished-room")


def test_backends_agree_on_the_same_scene_and_poses():
    """Depth within 1% on solid surfaces away from edges; mean absolute colour difference below 2 levels
    (pybullet samples textures nearest-texel and bakes vertex colours, raycast filters bilinearly)."""
    scene = furnished_room()
    views = ROOM_VIEWS
    with create_renderer("raycast", scene) as a, create_renderer("pybullet", scene) as b:
        rgb_a, depth_a = a.render(views)
        rgb_b, depth_b = b.render(views)
    np.testing.assert_array_equal(depth_a > 0, depth_b > 0)
    solid = away_from_edges(depth_a)
    assert solid.mean() > 0.8
    np.testing.assert_allclose(depth_b[solid], depth_a[solid], rtol=0.01)
    assert np.abs(rgb_a.astype(int) - rgb_b)[solid].mean() < 2


def away_from_edges(depth: np.ndarray) -> np.ndarray:
    """(N, H, W) mask of pixels that lie on one plane with their 4 neighbours: inverse depth is affine in pixel
    coordinates across a plane, so its second differences vanish except at occlusion edges and creases."""
    inverse = np.where(depth > 0, 1.0 / np.where(depth > 0, depth, 1.0), 0.0)
    solid = np.zeros(depth.shape, bool)
    centre = inverse[:, 1:-1, 1:-1]
    d2x = inverse[:, 1:-1, :-2] - 2 * centre + inverse[:, 1:-1, 2:]
    d2y = inverse[:, :-2, 1:-1] - 2 * centre + inverse[:, 2:, 1:-1]
    tolerance = 1e-3 * centre
    solid[:, 1:-1, 1:-1] = (centre > 0) & (np.abs(d2x) < tolerance) & (np.abs(d2y) < tolerance)
    return solid


def test_pybullet_splits_large_parts_into_chunks(monkeypatch):
    """A 200-triangle floor in chunks of at most 16 faces renders like the ray caster."""
    monkeypatch.setattr(pybullet_backend, "MAX_CHUNK_FACES", 16)
    n = 10
    xs, zs = np.meshgrid(np.linspace(-5, 5, n + 1), np.linspace(-5, 5, n + 1))
    vertices = np.stack([xs.ravel(), np.zeros(xs.size), zs.ravel()], 1).astype(np.float32)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    colours = (vertices[:, [0, 2, 0]] * 20 + 128).clip(0, 255).astype(np.uint8)
    scene = Scene([MeshPart(vertices, faces, np.zeros(3, np.uint8), vertex_colors=colours)])
    view = View([0.2, 1.6, 0.3], rotation_y(0.4) @ rotation_x(-0.6), CAMERA)
    with create_renderer("raycast", scene) as a, create_renderer("pybullet", scene) as b:
        rgb_a, depth_a = a.render([view])
        rgb_b, depth_b = b.render([view])
        assert pybullet.getNumBodies(physicsClientId=b._client) == math.ceil(200 / 16)
    solid = away_from_edges(depth_a)
    np.testing.assert_allclose(depth_b[solid], depth_a[solid], rtol=0.01)
    assert np.abs(rgb_a.astype(int) - rgb_b)[solid].mean() < 1


def test_pybullet_keeps_triangles_with_a_vertex_in_the_camera_plane():
    """TinyRenderer drops a triangle with a vertex exactly in the camera's z = 0 plane; the backend moves the
    eye a millimetre so the floor right under the camera is still drawn, with unchanged depth."""
    floor = Scene([quad([[-3, 0, 0], [3, 0, 0], [3, 0, -6], [-3, 0, -6]], (70, 70, 70)),
                   quad([[-3, 0, 6], [3, 0, 6], [3, 0, 0], [-3, 0, 0]], (70, 70, 70))])
    view = View([0.0, 1.5, 0.0], np.eye(3), CAMERA)  # looking down -Z: the shared edge z = 0 is in its plane
    with create_renderer("raycast", floor) as a, create_renderer("pybullet", floor) as b:
        _, depth_a = a.render([view])
        _, depth_b = b.render([view])
    np.testing.assert_array_equal(depth_b > 0, depth_a > 0)
    solid = away_from_edges(depth_a)
    np.testing.assert_allclose(depth_b[solid], depth_a[solid], rtol=1e-3)


def test_cast_rays_returns_distance_along_unit_directions():
    with create_renderer("raycast", box_room()) as renderer:
        assert isinstance(renderer, RayCaster)
        origin = np.array([0.3, 1.4, -0.2], np.float32)
        directions = np.array([[[0, 0, -1], [1, 0, 0]], [[0, 1, 0], [0.6, -0.8, 0]]], np.float32)
        rgb, t = renderer.cast_rays(origin, directions)
        assert rgb.shape == (2, 2, 3) and t.shape == (2, 2) and t.dtype == np.float32
        np.testing.assert_allclose(t, [[3.8, 2.2], [1.4, 1.4 / 0.8]], rtol=1e-5)
        np.testing.assert_array_equal(rgb[0, 0], WALL_COLORS[4])  # the z = -4 wall
        _, t_half = renderer.cast_rays(origin, directions * 2)  # t is in units of the direction's length
        np.testing.assert_allclose(t_half, t / 2, rtol=1e-5)


def test_cast_rays_misses_are_zero():
    with create_renderer("raycast", textured_wall((0, 0), (1, 1))) as renderer:
        rgb, t = renderer.cast_rays(np.zeros((3, 3), np.float32), np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0.]]))
    assert (t == 0).all() and (rgb == 0).all()


def test_pybullet_has_no_ray_casting():
    with create_renderer("pybullet", box_room()) as renderer:
        assert isinstance(renderer, Renderer) and not isinstance(renderer, RayCaster)


@pytest.mark.parametrize("backend", BACKENDS)
def test_views_must_share_one_camera(backend):
    with create_renderer(backend, box_room()) as renderer:
        with pytest.raises(ValueError, match="share one Camera"):
            renderer.render([ROOM_VIEWS[0], View(ROOM_VIEWS[0].origin, np.eye(3), Camera(32, 32, 60.0))])


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_mesh_arrays_raise_input_error_naming_file_and_field(backend):
    part = quad([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], name="door")
    part.faces = part.faces + 2
    with pytest.raises(InputError) as err:
        create_renderer(backend, Scene([part], path="house.glb"))
    assert str(err.value).startswith("house.glb: parts[0] (door).faces: indices must lie in [0, 4)")


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_sampler_value_gltf_does_not_define_names_the_part_and_field(backend):
    part = quad([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], name="door")
    part.uv, part.texture = np.zeros((4, 2), np.float32), np.zeros((2, 2, 3), np.uint8)
    part.texture_sampler = {"minFilter": 1234}
    with pytest.raises(InputError) as err:
        create_renderer(backend, Scene([part], path="house.glb"))
    assert str(err.value).startswith("house.glb: parts[0] (door).texture_sampler.minFilter: expected one of 9728")


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("mip_sizes, message", [((1,), "level 1 is (1, 1, 3), expected (2, 2, 3)"),
                                                ((2, 1, 1), "3 levels below a 4x4 level 0, which has 2")])
def test_a_files_mip_levels_of_the_wrong_size_name_the_part(backend, mip_sizes, message):
    part = quad([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], name="door", uv=np.zeros((4, 2), np.float32),
                texture=np.zeros((4, 4, 3), np.uint8),
                texture_mips=[np.zeros((size, size, 3), np.uint8) for size in mip_sizes])
    with pytest.raises(InputError) as err:
        create_renderer(backend, Scene([part], path="house.glb"))
    assert str(err.value).startswith(f"house.glb: parts[0] (door).texture_mips: {message}")


# --- registry -----------------------------------------------------------------------------------------


def test_registry_creates_built_in_backends_by_name():
    assert {"raycast", "pybullet", "gl"} <= set(available_renderers())
    for name in BACKENDS:
        with create_renderer(name, box_room()) as renderer:
            assert renderer.name == name and isinstance(renderer, Renderer)
    with create_renderer("raycast", box_room(), threads=2) as renderer:
        assert renderer.threads == 2


def test_unknown_renderer_lists_the_available_ones():
    with pytest.raises(InputError) as err:
        create_renderer("habitat", box_room())
    assert err.value.field == "renderer.name"
    assert "unknown renderer 'habitat'" in str(err.value) and "gl, pybullet, raycast" in str(err.value)


def test_unknown_setting_names_the_field_and_the_accepted_ones():
    with pytest.raises(InputError) as err:
        create_renderer("raycast", box_room(), thread=2)
    assert err.value.field == "renderer.settings.thread" and "accepts: threads" in str(err.value)


@pytest.mark.parametrize("name, settings, field, message", [
    ("raycast", {"threads": 2, "thread": 2}, "renderer.settings.thread", "accepts: threads"),
    ("pybullet", {"shadows": True}, "renderer.settings.shadows", "accepts: near, far, double_sided"),
    ("habitat", {}, "renderer.name", "unknown renderer 'habitat'; available: gl, pybullet, raycast"),
])
def test_renderer_settings_are_checked_against_the_backend(name, settings, field, message):
    with pytest.raises(InputError) as err:
        check_renderer_settings(name, settings)
    assert err.value.field == field and message in err.value.message


def test_checking_renderer_settings_creates_no_renderer(monkeypatch):
    from dataforge import render

    created = []

    class Toy:
        def __init__(self, scene, grey=7):
            created.append(grey)

    monkeypatch.setattr(render, "_registered", {"toy": Toy, "any": lambda scene, **settings: created.append(1)})
    check_renderer_settings("toy", {"grey": 3})
    check_renderer_settings("any", {"whatever": 1})  # a factory taking **settings takes every setting
    check_renderer_settings("raycast", {"threads": 2})
    check_renderer_settings("pybullet", {"near": 0.05, "far": 50.0, "double_sided": False})
    assert created == []


@pytest.mark.parametrize("backend, settings, field", [("raycast", {"threads": -1}, "renderer.settings.threads"),
                                                      ("pybullet", {"near": 1.0, "far": 0.5},
                                                       "renderer.settings.near"),
                                                      ("gl", {"near": 1.0, "far": 0.5}, "renderer.settings.near"),
                                                      ("gl", {"threads": -1}, "renderer.settings.threads")])
def test_bad_setting_values_name_the_field(backend, settings, field):
    with pytest.raises(InputError) as err:
        create_renderer(backend, box_room(), **settings)
    assert err.value.field == field


def test_third_party_backend_is_found_through_its_entry_point(tmp_path, monkeypatch):
    """A fake installed distribution declaring a ``dataforge.renderers`` entry point, found by
    importlib.metadata exactly as a pip-installed plug-in would be."""
    (tmp_path / "toy_backend.py").write_text(textwrap.dedent("""
        import numpy as np

        class ToyRenderer:
            name = "toy"

            def __init__(self, scene, grey=7):
                self.grey = grey

            def render(self, views):
                camera = views[0].camera
                shape = (len(views), camera.height, camera.width)
                return np.full(shape + (3,), self.grey, np.uint8), np.ones(shape, np.float32)

            def close(self):
                pass
    """))
    dist_info = tmp_path / "toy_backend-1.0.dist-info"
    dist_info.mkdir()
    (dist_info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-backend\nVersion: 1.0\n")
    (dist_info / "entry_points.txt").write_text("[dataforge.renderers]\ntoy = toy_backend:ToyRenderer\n")
    monkeypatch.syspath_prepend(str(tmp_path))

    assert "toy" in available_renderers()
    renderer = create_renderer("toy", box_room(), grey=9)
    rgb, depth = renderer.render(ROOM_VIEWS[:2])
    assert rgb.shape == (2, 72, 96, 3) and (rgb == 9).all() and isinstance(renderer, Renderer)
    with pytest.raises(InputError, match="accepts: grey"):
        create_renderer("toy", box_room(), gray=9)


def test_register_renderer_overrides_by_name(monkeypatch):
    from dataforge import render

    monkeypatch.setattr(render, "_registered", {})
    created = []
    register_renderer("raycast", lambda scene, **settings: created.append(settings) or "stub")
    assert create_renderer("raycast", box_room(), anything=1) == "stub" and created == [{"anything": 1}]
    register_renderer("mine", "dataforge.render.raycast:RaycastRenderer")
    assert "mine" in available_renderers()
    with create_renderer("mine", box_room()) as renderer:
        assert renderer.name == "raycast"


# --- worker processes ---------------------------------------------------------------------------------


def _render_in_child(backend, queue):
    with create_renderer(backend, box_room()) as renderer:
        queue.put(renderer.render(ROOM_VIEWS[:2]))


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_works_when_created_in_a_forked_worker(backend):
    """As in a build: the parent has already rendered (thread pools started), the child builds its own; a
    backend that is not fork-safe (gl) gets a spawned worker, as local builds give it."""
    from dataforge.render import renderer_factory

    with create_renderer(backend, box_room()) as renderer:
        expected = renderer.render(ROOM_VIEWS[:2])
    fork_safe = getattr(renderer_factory(backend), "fork_safe", True)
    context = multiprocessing.get_context("fork" if fork_safe else "spawn")
    queue = context.Queue()
    child = context.Process(target=_render_in_child, args=(backend, queue))
    child.start()
    rgb, depth = queue.get(timeout=60)
    child.join(timeout=60)
    assert child.exitcode == 0
    np.testing.assert_array_equal(rgb, expected[0])
    np.testing.assert_array_equal(depth, expected[1])
