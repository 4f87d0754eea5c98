"""Meshes of the demo house: textured walls and floors per room, a flat-coloured ceiling, furniture with flat
material colours and vertex-coloured plants and lamps; exported to glb Y-up (Habitat) or Z-up (Matterport).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from .layout import DOOR_HEIGHT, Furniture, House, Rect, axis_rect
from .textures import PATTERNS, TEXTURE_SIZE

TEXTURE_TILE = 1.0          # metres covered by one repeat of a wall or floor texture
CEILING_RGB = (240, 240, 235)
POT_HEIGHT = 0.35
# Baked into a Z-up file so that Habitat's (x, y, z) -> (x, z, -y) brings it back: (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])
# Which world axes a face's texture coordinates follow, by the axis its normal points along.
_UV_AXES = np.array([[2, 1], [0, 2], [0, 1]])


def house_scene(house: House, up_axis: str = "y") -> trimesh.Scene:
    """The trimesh scene of ``house``; ``up_axis="z"`` bakes the Matterport Z-up frame into the vertices."""
    scene = trimesh.Scene()
    meshes = [(f"{room.name} walls", _walls(house, room.index)) for room in house.rooms]
    meshes += [(f"{room.name} floor", _floor(house, room.index)) for room in house.rooms]
    meshes.append(("ceiling", _ceiling(house)))
    meshes += [(f"{item.name.replace(' ', '_')}_{i}", _furniture(item)) for i, item in enumerate(house.furniture)]
    for name, mesh in meshes:
        if up_axis == "z":
            mesh.apply_transform(Y_UP_TO_Z_UP)
        scene.add_geometry(mesh, geom_name=name, node_name=name)
    return scene


def write_house_glb(house: House, path, up_axis: str = "y") -> Path:
    """Write ``house`` to ``path`` as glb and return the path; the bytes depend only on the arguments."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(house_scene(house, up_axis).export(file_type="glb"))
    return path


def box_mesh(lo, hi) -> trimesh.Trimesh:
    """Axis-aligned box from corner ``lo`` (3,) to ``hi`` (3,) metres, one vertex per triangle corner."""
    return _unmerged(trimesh.creation.box(bounds=np.array([lo, hi], dtype=np.float64)))


def planar_uv(mesh: trimesh.Trimesh, uv_scale: float) -> np.ndarray:
    """(V, 2) UVs of a mesh whose faces are ``arange(V).reshape(-1, 3)`` (one vertex per corner): world
    coordinates projected onto the axis plane each face is closest to, ``uv_scale`` metres per repeat."""
    axes = _UV_AXES[np.repeat(np.abs(mesh.face_normals).argmax(axis=1), 3)]
    return np.take_along_axis(mesh.vertices, axes, axis=1) / uv_scale


def _unmerged(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    corners = mesh.vertices[mesh.faces].reshape(-1, 3)
    return trimesh.Trimesh(corners, np.arange(len(corners)).reshape(-1, 3), process=False)


def _textured(mesh: trimesh.Trimesh, name: str, image: np.ndarray) -> trimesh.Trimesh:
    """``mesh`` (one vertex per corner) with planar UVs and a material showing ``image``."""
    material = matte_material(name, baseColorTexture=Image.fromarray(image))
    mesh.visual = trimesh.visual.TextureVisuals(uv=planar_uv(mesh, TEXTURE_TILE), material=material)
    return mesh


def matte_material(name: str, rgb=(255, 255, 255), **kwargs) -> trimesh.visual.material.PBRMaterial:
    """A matte (non-metallic, fully rough) PBR material, as glTF otherwise defaults to metal."""
    return trimesh.visual.material.PBRMaterial(name=name, baseColorFactor=(*rgb, 255), metallicFactor=0.0,
                                               roughnessFactor=1.0, **kwargs)


def _room_texture(house: House, room: int, look: tuple[str, tuple], surface: int) -> np.ndarray:
    pattern, colour = look
    rng = np.random.default_rng([house.seed, room, surface])
    return PATTERNS[pattern](rng, TEXTURE_SIZE, colour)


def _walls(house: House, room: int) -> trimesh.Trimesh:
    strips, openings = house.walls_of(room)
    boxes = [_prism(r, 0.0, house.wall_height) for r in strips]
    boxes += [_prism(r, DOOR_HEIGHT, house.wall_height) for r in openings]
    walls = trimesh.util.concatenate(boxes)
    image = _room_texture(house, room, house.rooms[room].wall_texture, 0)
    return _textured(walls, f"{house.rooms[room].name} wall", image)


def _floor(house: House, room: int) -> trimesh.Trimesh:
    cell = house.rooms[room].cell
    floor = _quad(cell, 0.0, facing_up=True)
    image = _room_texture(house, room, house.rooms[room].floor_texture, 1)
    return _textured(floor, f"{house.rooms[room].name} floor", image)


def _ceiling(house: House) -> trimesh.Trimesh:
    ceiling = trimesh.util.concatenate([_quad(r.cell, house.wall_height, facing_up=False) for r in house.rooms])
    ceiling.visual = trimesh.visual.TextureVisuals(material=matte_material("ceiling", CEILING_RGB))
    return ceiling


def _quad(rect: Rect, y: float, facing_up: bool) -> trimesh.Trimesh:
    """Horizontal rectangle at height ``y`` whose normal points up (floor) or down (ceiling)."""
    vertices = np.array([[rect.x0, y, rect.z0], [rect.x1, y, rect.z0], [rect.x1, y, rect.z1],
                         [rect.x0, y, rect.z1]])
    faces = np.array([[0, 3, 2], [0, 2, 1]]) if facing_up else np.array([[0, 2, 3], [0, 1, 2]])
    return _unmerged(trimesh.Trimesh(vertices, faces, process=False))


def _prism(rect: Rect, y0: float, y1: float) -> trimesh.Trimesh:
    """Box on the footprint ``rect`` from height ``y0`` to ``y1``."""
    return box_mesh((rect.x0, y0, rect.z0), (rect.x1, y1, rect.z1))


def _furniture(item: Furniture) -> trimesh.Trimesh:
    mesh = trimesh.util.concatenate(_SHAPES.get(item.kind.name, _block)(item))
    if item.kind.vertex_coloured:
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=_vertex_paint(item, mesh.vertices))
    else:
        mesh.visual = trimesh.visual.TextureVisuals(material=matte_material(item.name, item.rgb))
    return mesh


def _sub_rect(rect: Rect, facing: np.ndarray, start: float, end: float) -> Rect:
    """The slice of ``rect`` between fractions ``start`` and ``end`` of its depth, measured from the back
    (the wall it stands against) towards ``facing``."""
    axis = int(np.abs(facing).argmax())
    back = (rect.lo if facing[axis] > 0 else rect.hi)[axis]
    depth = np.sign(facing[axis]) * (rect.hi - rect.lo)[axis]
    return axis_rect(axis, (back + start * depth, back + end * depth), (rect.lo[1 - axis], rect.hi[1 - axis]))


def _side_rect(rect: Rect, facing: np.ndarray, start: float, end: float) -> Rect:
    """The slice of ``rect`` between fractions ``start`` and ``end`` of its width along the wall."""
    return _sub_rect(rect, np.abs(facing[::-1]), start, end)


def _block(item: Furniture) -> list[trimesh.Trimesh]:
    return [_prism(item.footprint, 0.0, item.kind.height)]


def _table(item: Furniture) -> list[trimesh.Trimesh]:
    f, h, leg = item.footprint, item.kind.height, 0.06
    legs = [Rect(x, z, x + leg, z + leg) for x in (f.x0, f.x1 - leg) for z in (f.z0, f.z1 - leg)]
    return [_prism(f, h - 0.05, h)] + [_prism(r, 0.0, h - 0.05) for r in legs]


def _sofa(item: Furniture) -> list[trimesh.Trimesh]:
    f, h = item.footprint, item.kind.height
    return [_prism(f, 0.0, 0.5 * h), _prism(_sub_rect(f, item.facing, 0.0, 0.25), 0.5 * h, h)]


def _bed(item: Furniture) -> list[trimesh.Trimesh]:
    f, h = item.footprint, item.kind.height
    return [_prism(f, 0.0, 0.55 * h), _prism(_side_rect(f, item.facing, 0.0, 0.05), 0.55 * h, h)]


def _bookshelf(item: Furniture) -> list[trimesh.Trimesh]:
    f, h, board = item.footprint, item.kind.height, 0.03
    parts = [_prism(_sub_rect(f, item.facing, 0.0, 0.1), 0.0, h)]
    parts += [_prism(_side_rect(f, item.facing, a, b), 0.0, h) for a, b in ((0.0, 0.03), (0.97, 1.0))]
    parts += [_prism(f, y, y + board) for y in np.linspace(0.0, h - board, 5)]
    return parts


def _plant(item: Furniture) -> list[trimesh.Trimesh]:
    f = item.footprint
    radius = min(f.x1 - f.x0, f.z1 - f.z0) / 2
    pot = _cylinder(f.centre, 0.0, POT_HEIGHT, 0.6 * radius)
    foliage = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    foliage.apply_translation([f.centre[0], POT_HEIGHT + 0.8 * radius, f.centre[1]])   # resting in the pot
    return [pot, foliage]


def _lamp(item: Furniture) -> list[trimesh.Trimesh]:
    f, h = item.footprint, item.kind.height
    radius = min(f.x1 - f.x0, f.z1 - f.z0) / 2
    return [_cylinder(f.centre, 0.0, 0.04, 0.8 * radius), _cylinder(f.centre, 0.04, h - 0.3, 0.03),
            _cylinder(f.centre, h - 0.3, h, radius)]


def _cylinder(centre, y0: float, y1: float, radius: float, sections: int = 20) -> trimesh.Trimesh:
    """Vertical cylinder standing on ``centre`` (2,) (x, z) from height ``y0`` to ``y1``."""
    cylinder = trimesh.creation.cylinder(radius=radius, height=y1 - y0, sections=sections)
    cylinder.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    cylinder.apply_translation([centre[0], (y0 + y1) / 2, centre[1]])
    return cylinder


def _vertex_paint(item: Furniture, vertices: np.ndarray) -> np.ndarray:
    """(V, 4) uint8 RGBA: a dark-to-light gradient with height, and a terracotta pot for the plant."""
    t = (vertices[:, 1] / vertices[:, 1].max())[:, None]
    if item.kind.name == "plant":
        rgb = np.where(vertices[:, 1:2] <= POT_HEIGHT, [150, 80, 50], (1 - t) * [20, 90, 30] + t * [120, 200, 80])
    else:
        rgb = (1 - t) * [60, 60, 60] + t * [250, 220, 150]
    return np.concatenate([np.round(rgb), np.full((len(vertices), 1), 255)], axis=1).astype(np.uint8)


_SHAPES = {"table": _table, "desk": _table, "sofa": _sofa, "armchair": _sofa, "bed": _bed,
           "bookshelf": _bookshelf, "plant": _plant, "lamp": _lamp}
