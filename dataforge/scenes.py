"""Scene meshes as plain arrays in the Habitat frame (Y up), loaded with trimesh and cached per process.

A ``Scene`` is a list of ``MeshPart``s, one per material, so every renderer backend shades the same data the
same way and none of them touches trimesh.
"""
from __future__ import annotations

import logging
from contextlib import contextmanager

import functools
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import NamedTuple

import cv2
import numpy as np
import trimesh

from .errors import InputError
from .gltf_samplers import TextureSampler, material_samplers


@dataclass
class MeshPart:
    """One material's triangles.

    vertices: (V, 3) float32 metres in the Habitat frame (Y up).
    faces: (F, 3) int32 indices into ``vertices``.
    Colour comes from the first of these that is set:
    texture: (H, W, 3) uint8 RGB image, sampled with ``uv``: (V, 2) float32, trimesh convention
        ((0, 0) is the bottom-left corner of the image), filtered and wrapped as ``sampler`` says (the glTF
        file's; by default trilinear mipmapping, uv repeating outside [0, 1]).
    vertex_colors: (V, 3) uint8 RGB.
    color: (3,) uint8 RGB flat material colour (always set; the fallback).
    """

    vertices: np.ndarray
    faces: np.ndarray
    color: np.ndarray
    vertex_colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    name: str = ""
    sampler: TextureSampler = TextureSampler()


@dataclass
class Scene:
    """A loaded scene: its ``parts`` and the ``path`` it came from (for error messages and cache keys)."""

    parts: list[MeshPart]
    path: str = ""

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 min and max corner in metres."""
        v = np.concatenate([p.vertices for p in self.parts])
        return np.stack([v.min(axis=0), v.max(axis=0)]).astype(np.float64)

    @property
    def triangle_count(self) -> int:
        return sum(len(p.faces) for p in self.parts)


UP_AXES = ("y", "z")
SCENE_CACHE_SIZE = 2  # decoded mp3d / HM3D textures take hundreds of MB per scene
SCENE_DATASETS_PREFIX = ("data", "scene_datasets")
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tga", ".tif", ".tiff", ".webp", ".gif", ".ktx", ".ktx2"}

DEFAULT_RGB = np.asarray(trimesh.visual.color.DEFAULT_COLOR[:3], dtype=np.uint8)

# Habitat's rotation of a Z-up file into its Y-up frame: (x, y, z) -> (x, z, -y), -90 degrees about X.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def load_scene(path, up_axis: str = "y") -> Scene:
    """Load a glb / gltf / obj(+mtl) / ply mesh into a ``Scene`` in the Habitat frame (Y up).

    Scene-graph transforms are applied; geometry that shares a material is merged into one ``MeshPart``.
    ``up_axis="z"`` rotates a Z-up file (Matterport mp3d glb) into Y-up as Habitat does.
    Raises InputError (field "mesh", "material" or "texture") for a missing, empty or corrupt mesh and for a
    file the mesh refers to that is missing.
    """
    rotation = _up_axis_rotation(path, up_axis)
    tri_scene = _read_trimesh_scene(Path(path))
    groups: dict[tuple, _PartBuilder] = {}
    for node in tri_scene.graph.nodes_geometry:
        transform, geometry_name = tri_scene.graph[node]
        mesh = tri_scene.geometry[geometry_name]
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue
        _check_indices(path, mesh)
        surface = _colour_source(mesh)
        if surface.key not in groups:
            groups[surface.key] = _PartBuilder(surface.kind, surface.material)
        matrix = rotation @ np.asarray(transform)[:3, :3]
        world = surface.vertices @ matrix.T + rotation @ np.asarray(transform)[:3, 3]
        # a mirroring transform flips the winding; reverse it so faces stay front-facing
        faces = surface.faces[:, ::-1] if np.linalg.det(matrix) < 0 else surface.faces
        groups[surface.key].add(world, faces, **surface.attributes)
    parts = [group.build() for group in groups.values()]
    if not parts:
        raise InputError(path, "mesh", "the mesh has no triangles")
    samplers = material_samplers(path)
    for part in parts:
        if part.texture is not None:
            part.sampler = samplers.for_material(part.name)
    return Scene(parts=parts, path=str(path))


def get_scene(path, up_axis: str = "y") -> Scene:
    """``load_scene`` through a per-process LRU cache of ``SCENE_CACHE_SIZE`` scenes.

    Keyed by resolved path, up axis and modification time, so a worker loads each scene once and an edited
    file is loaded again. The returned arrays are read-only because every caller shares them.
    """
    resolved = Path(path).resolve()
    try:
        mtime_ns = resolved.stat().st_mtime_ns
    except OSError as err:
        raise InputError(path, "mesh", f"cannot read the mesh file: {err.strerror or err}") from None
    return _cached_scene(str(resolved), up_axis, mtime_ns)


def resolve_scene_path(scenes_root, scene_id: str) -> Path:
    """Path of the file for an episode's ``scene_id`` (e.g. "mp3d/<scan>/<scan>.glb") under ``scenes_root``.

    Tries the id as given, then without a leading "data/scene_datasets/" (as some episode files write it).
    """
    root = Path(scenes_root)
    parts = PurePosixPath(scene_id).parts
    candidates = [root / scene_id]
    if parts[:2] == SCENE_DATASETS_PREFIX:
        candidates.append(root.joinpath(*parts[2:]))
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    tried = ", ".join(str(c) for c in candidates)
    raise InputError(root, "scene_id", f"no scene file for {scene_id!r}; tried {tried}")


@functools.lru_cache(maxsize=SCENE_CACHE_SIZE)
def _cached_scene(path: str, up_axis: str, mtime_ns: int) -> Scene:
    scene = load_scene(path, up_axis)
    for part in scene.parts:
        for array in (part.vertices, part.faces, part.color, part.vertex_colors, part.uv, part.texture):
            if array is not None:
                array.setflags(write=False)
    return scene


def _up_axis_rotation(path, up_axis: str) -> np.ndarray:
    if up_axis not in UP_AXES:
        raise InputError(path, "up_axis", f"expected one of {', '.join(UP_AXES)}, got {up_axis!r}")
    return Z_UP_TO_Y_UP if up_axis == "z" else np.eye(3)


class _RecordingResolver(trimesh.resolvers.FilePathResolver):
    """Resolves files a mesh refers to (mtl, textures, gltf buffers) and remembers the ones that fail."""

    def __init__(self, source):
        super().__init__(source)
        self.failed: list[tuple[str, str]] = []

    def get(self, name):
        try:
            return super().get(name)
        except Exception as err:
            self.failed.append((name, "file not found" if isinstance(err, FileNotFoundError) else str(err)))
            raise


class _FailedImages(logging.Handler):
    """Collects trimesh's "failed to load image" debug records: trimesh drops an undecodable texture and
    carries on with a flat colour, which would silently give untextured renders."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.count = 0

    def emit(self, record):
        if "failed to load image" in record.getMessage():
            self.count += 1


@contextmanager
def _watch_failed_images():
    logger = logging.getLogger("trimesh")
    handler, level = _FailedImages(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    try:
        yield handler
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def _read_trimesh_scene(path: Path) -> trimesh.Scene:
    if not path.is_file():
        raise InputError(path, "mesh", "mesh file not found")
    if path.stat().st_size == 0:
        raise InputError(path, "mesh", "the mesh file is empty")
    resolver = _RecordingResolver(path)
    try:
        with _watch_failed_images() as failed_images:
            loaded = trimesh.load(path, force="scene", process=False, resolver=resolver)
        error = None
    except Exception as err:  # trimesh raises anything from ValueError to IndexError on a broken file
        loaded, error, failed_images = None, err, None
    if resolver.failed:
        name, reason = resolver.failed[0]
        raise InputError(path, _referenced_file_field(name),
                         f"referenced file {name!r} ({path.parent / name}): {reason}")
    if error is not None:
        raise InputError(path, "mesh", f"cannot read the mesh: {type(error).__name__}: {error}")
    if failed_images.count:
        raise InputError(path, "texture", f"{failed_images.count} texture image(s) do not decode")
    return loaded


def _referenced_file_field(name: str) -> str:
    suffix = PurePosixPath(name.strip()).suffix.lower()
    if suffix in IMAGE_SUFFIXES:
        return "texture"
    return "material" if suffix == ".mtl" else "mesh"


def _check_indices(path, mesh: trimesh.Trimesh) -> None:
    faces = np.asarray(mesh.faces)
    if faces.min() < 0 or faces.max() >= len(mesh.vertices):
        raise InputError(path, "mesh", "face indices out of range of the vertex list")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError(path, "mesh", "non-finite vertex coordinates")


class _Surface(NamedTuple):
    """One geometry's triangles and where its colour comes from ("texture", "vertex" or "flat")."""

    key: tuple
    kind: str
    material: object
    vertices: np.ndarray
    faces: np.ndarray
    attributes: dict


def _colour_source(mesh: trimesh.Trimesh) -> _Surface:
    """Texture beats vertex colours beats the flat material colour, as documented on ``MeshPart``."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals) and visual.material is not None:
        material = visual.material
        if _material_image(material) is not None and visual.uv is not None and len(visual.uv) == len(vertices):
            return _Surface(("texture", id(material)), "texture", material, vertices, faces, {"uv": visual.uv})
        colours = visual.vertex_attributes.get("color")
        if colours is not None and len(colours) == len(vertices):
            return _Surface(("vertex", id(material)), "vertex", material, vertices, faces,
                            {"vertex_colors": _tint(np.asarray(colours)[:, :3], _base_colour(material))})
        return _Surface(("flat", id(material)), "flat", material, vertices, faces, {})
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        return _Surface(("vertex", None), "vertex", None, vertices, faces,
                        {"vertex_colors": np.asarray(visual.vertex_colors)[:, :3]})
    if kind == "face":  # unmerge so each corner carries its face's colour
        corners = np.repeat(np.asarray(visual.face_colors)[:, :3], 3, axis=0)
        return _Surface(("vertex", None), "vertex", None, vertices[faces].reshape(-1, 3),
                        np.arange(3 * len(faces)).reshape(-1, 3), {"vertex_colors": corners})
    return _Surface(("flat", None), "flat", None, vertices, faces, {})


def _base_colour(material) -> np.ndarray:
    """(3,) uint8 RGB: PBR baseColorFactor (glTF default white) or the SimpleMaterial diffuse colour."""
    if isinstance(material, trimesh.visual.material.PBRMaterial):
        factor = material.baseColorFactor
        return np.full(3, 255, np.uint8) if factor is None else trimesh.visual.color.to_rgba(factor)[:3]
    return trimesh.visual.color.to_rgba(material.main_color)[:3]


def _material_image(material):
    image = getattr(material, "baseColorTexture", None)
    return getattr(material, "image", None) if image is None else image


def _tint(rgb: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """uint8 RGB multiplied by a uint8 colour factor, as glTF combines baseColorFactor with texture/COLOR_0."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if np.all(factor == 255):
        return rgb
    return np.round(rgb * (factor.astype(np.float32) / 255.0)).astype(np.uint8)


def _mean_rgb(pixels: np.ndarray) -> np.ndarray:
    """(3,) float64 mean of uint8 RGB values (..., 3); OpenCV's is ~80x faster than numpy's on a texture."""
    return np.array(cv2.mean(np.ascontiguousarray(pixels).reshape(-1, 1, 3))[:3])


class _PartBuilder:
    """Collects the triangles of one material across scene-graph nodes, then concatenates them."""

    def __init__(self, kind: str, material):
        if material is None:
            self.name, self.colour = ("vertex_colors" if kind == "vertex" else "default"), DEFAULT_RGB
        else:
            self.name, self.colour = material.name or "", _base_colour(material)
        self.texture = None
        if kind == "texture":
            self.texture = _tint(np.asarray(_material_image(material).convert("RGB")), self.colour)
        self.vertices, self.faces, self.uv, self.vertex_colors = [], [], [], []
        self.count = 0

    def add(self, vertices, faces, uv=None, vertex_colors=None):
        self.vertices.append(vertices)
        self.faces.append(faces + self.count)
        self.count += len(vertices)
        if uv is not None:
            self.uv.append(uv)
        if vertex_colors is not None:
            self.vertex_colors.append(vertex_colors)

    def build(self) -> MeshPart:
        vertex_colors = np.concatenate(self.vertex_colors).astype(np.uint8) if self.vertex_colors else None
        if self.texture is not None:
            colour = _mean_rgb(self.texture)
        elif vertex_colors is not None:
            colour = _mean_rgb(vertex_colors)
        else:
            colour = self.colour
        return MeshPart(
            vertices=np.concatenate(self.vertices).astype(np.float32),
            faces=np.concatenate(self.faces).astype(np.int32),
            color=np.round(colour).astype(np.uint8),
            vertex_colors=vertex_colors,
            uv=np.concatenate(self.uv).astype(np.float32) if self.uv else None,
            texture=self.texture,
            name=self.name,
        )
