"""Scene meshes as plain arrays in the Habitat frame (Y up), loaded (glTF by ``gltf``, the rest by trimesh) and
cached per process.

A ``Scene`` is a list of ``MeshPart``s, one per material, so every renderer backend shades the same data the
same way and none of them touches trimesh.
"""
from __future__ import annotations

import hashlib
import logging
import os
import posixpath
import re
import sys
from contextlib import contextmanager

import functools
from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import NamedTuple

import cv2
import numpy as np
import trimesh

from .errors import InputError
from . import scene_cache
from .gltf import read_gltf, referenced_file_field, referenced_files
from .gltf_samplers import TextureSampler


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
    texture_mips: the file's own mip levels of ``texture`` below level 0 (KTX2 textures carry them), each
        (H, W, 3) uint8 RGB half the size of the one before; None when the file has none.
    texture_sampler: the glTF sampler object of ``texture`` (magFilter, minFilter, wrapS, wrapT as the glTF
        spec numbers them; {} = the defaults: linear filtering, repeat); None when the file is not glTF.
    mip_levels: every level of ``texture`` below level 0 down to 1 x 1 as ``mip_chain`` makes them (the file's
        own, then halvings), when the decoded-scene cache holds them (memory-mapped, shared by every process);
        None: the renderer that needs them makes them.
    """

    vertices: np.ndarray
    faces: np.ndarray
    color: np.ndarray
    vertex_colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    name: str = ""
    texture_mips: list[np.ndarray] | None = None
    texture_sampler: dict | None = None
    mip_levels: tuple | None = None

    @property
    def sampler(self) -> TextureSampler:
        """``texture_sampler`` as OpenGL sampler state; the glTF defaults (trilinear mipmapping, repeat) when
        the file gives none or is not glTF. InputError for a value glTF does not define."""
        return TextureSampler.from_gltf(self.texture_sampler or {})


@dataclass
class Scene:
    """A loaded scene: its ``parts`` and the ``path`` it came from (for error messages and cache keys);
    ``cache_entry`` the decoded-scene cache entry its arrays are mapped from (None: not cached, and for a Scene
    made of other parts), next to which a renderer may keep tables of its own (``scene_cache.derived_entry``)."""

    parts: list[MeshPart]
    path: str = ""
    cache_entry: Path | None = None

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 min and max corner in metres."""
        v = np.concatenate([p.vertices for p in self.parts])
        return np.stack([v.min(axis=0), v.max(axis=0)]).astype(np.float64)

    @property
    def triangle_count(self) -> int:
        return sum(len(p.faces) for p in self.parts)


UP_AXES = ("y", "z")
SCENE_CACHE_SIZE = 1  # a worker renders one scene at a time; an MP3D / HM3D scene takes hundreds of MB
SCENE_DATASETS_PREFIX = ("data", "scene_datasets")
SCENE_FILE_SUFFIXES = (".basis.glb", ".glb")  # HM3D's habitat file first, its plain glb second
HM3D_FOLDER = re.compile(r"(\d{5})-(\w+)")     # "00800-TEEsavR23oF" holds TEEsavR23oF.basis.glb
SCENE_SEARCH_DEPTH = 3  # <root>/hm3d/<split>/<nnnnn>-<id>/
_SCENE_INDEXES: dict[str, dict[str, list[Path]]] = {}
GLTF_SUFFIXES = {".glb", ".gltf"}

DEFAULT_RGB = np.asarray(trimesh.visual.color.DEFAULT_COLOR[:3], dtype=np.uint8)  # obj / ply without a colour
# A glTF primitive without a material has the specification's default material: baseColorFactor (1, 1, 1, 1)
# and no texture. habitat-sim does the same: such a mesh node keeps its empty material id, the key of its
# default material, whose base colour is 1.0 (ResourceManager::initDefaultMaterials / buildDefaultMaterial).
GLTF_DEFAULT_RGB = np.full(3, 255, dtype=np.uint8)

# Habitat's rotation of a Z-up file into its Y-up frame: (x, y, z) -> (x, z, -y), -90 degrees about X.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def load_scene(path, up_axis: str = "y") -> Scene:
    """Load a glb / gltf / obj(+mtl) / ply mesh into a ``Scene`` in the Habitat frame (Y up).

    Scene-graph transforms are applied; geometry that shares a material is merged into one ``MeshPart``.
    ``up_axis="z"`` rotates a Z-up file (Matterport mp3d glb) into Y-up as Habitat does. glTF files are read
    by ``dataforge.gltf`` (its SUPPORTED_EXTENSIONS: Draco, meshopt, KTX2 / Basis textures, ...), the other
    formats by trimesh.
    Raises InputError (field "mesh", "material" or "texture", or a glTF extension's name) for a missing, empty
    or corrupt mesh, for a file the mesh refers to that is missing, and for a glTF extension that is required
    but not supported or whose decoder package is not installed.
    """
    rotation = _up_axis_rotation(path, up_axis)
    _check_mesh_file(Path(path))
    gltf = Path(path).suffix.lower() in GLTF_SUFFIXES
    surfaces = _gltf_surfaces(Path(path)) if gltf else _trimesh_surfaces(Path(path))
    groups: dict[tuple, _PartBuilder] = {}
    for surface in surfaces:
        _check_indices(path, surface.vertices, surface.faces)
        if surface.key not in groups:
            groups[surface.key] = _PartBuilder(surface.kind, surface.material)
        matrix = rotation @ surface.transform[:3, :3]
        world = surface.vertices @ matrix.T + rotation @ surface.transform[:3, 3]
        # a mirroring transform flips the winding; reverse it so faces stay front-facing
        faces = surface.faces[:, ::-1] if np.linalg.det(matrix) < 0 else surface.faces
        groups[surface.key].add(world, faces, **surface.attributes)
    parts = [group.build() for group in groups.values()]
    if not any(len(part.faces) for part in parts):
        raise InputError(path, "mesh", "the mesh has no triangles")
    for part in parts:
        _check_sampler(path, part)
    return Scene(parts=parts, path=str(path))


def _check_sampler(path, part: MeshPart) -> None:
    """A textured part's glTF sampler must be one OpenGL defines; checked at load, naming the file."""
    try:
        part.sampler
    except InputError as err:
        raise InputError(path, err.field, f"{err.message} (material {part.name!r})") from None


def get_scene(path, up_axis: str = "y") -> Scene:
    """``load_scene`` through a per-process cache of the last ``SCENE_CACHE_SIZE`` scenes (``release_scenes``
    empties it) and, for glTF files, the decoded-scene cache (``scene_cache``): the scene's arrays memory-mapped
    from the entry of this file, decoded and written there first when there is none.

    Keyed by resolved path, up axis and modification time, so a worker loads each scene once and an edited
    file is loaded again. The returned arrays are read-only because every caller (and, mapped, every process)
    shares them.
    """
    return _cached_scene(*scene_file_key(path), up_axis)


def scene_file_key(path) -> tuple[str, int]:
    """(resolved path, modification time in ns) of a scene file, what ``get_scene`` keys it by: an edited file is
    another scene. InputError when the file cannot be read."""
    resolved = Path(path).resolve()
    try:
        return str(resolved), resolved.stat().st_mtime_ns
    except OSError as err:
        raise InputError(path, "mesh", f"cannot read the mesh file: {err.strerror or err}") from None


def release_scenes() -> None:
    """Let go of the scenes ``get_scene`` keeps, so that their memory is freed once no caller holds them."""
    _cached_scene.cache_clear()


def resolve_scene_path(scenes_root, scene_id: str) -> Path:
    """Path of the file for an episode's ``scene_id`` under ``scenes_root``.

    Tries the id as a path ("mp3d/<scan>/<scan>.glb", "hm3d/<split>/<nnnnn>-<id>/<id>.basis.glb"), then
    without a leading "data/scene_datasets/" (as some episode files write it), then looks the bare scene name
    up (``scene_name``: "TEEsavR23oF" for "00800-TEEsavR23oF", for a bare "TEEsavR23oF" or for a path of
    another layout) among the folders up to ``SCENE_SEARCH_DEPTH`` levels below the root: a folder
    "<nnnnn>-<id>" (HM3D) or "<id>" (MP3D) holding "<id>.basis.glb" or "<id>.glb", in that order.
    """
    root = Path(scenes_root)
    _check_stays_under_root(root, scene_id)
    parts = PurePosixPath(scene_id).parts
    candidates = [root / scene_id]
    if parts[:2] == SCENE_DATASETS_PREFIX:
        candidates.append(root.joinpath(*parts[2:]))
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    name = scene_name(scene_id)
    found = _scene_index(root).get(name) or _scene_index(root, rebuild=True).get(name, [])
    if len(found) > 1:
        raise InputError(root, "scene_id", f"scene {scene_id!r} is ambiguous: "
                                           + ", ".join(str(path) for path in found))
    if found:
        return found[0]
    tried = ", ".join(str(c) for c in candidates)
    raise InputError(root, "scene_id", f"no scene file for {scene_id!r}; tried {tried}, and no folder {name} or "
                                       f"<nnnnn>-{name} holding {name}.basis.glb or {name}.glb within "
                                       f"{SCENE_SEARCH_DEPTH} levels of the scenes root")


def canonical_scene_id(scenes_root, scene_path) -> str:
    """The one id of the scene file ``scene_path`` (as ``resolve_scene_path`` found it under ``scenes_root``):
    its path below the root, "/"-separated and normalised, whatever spelling of the id led to it
    ("TEEsavR23oF", "00800-TEEsavR23oF", "data/scene_datasets/hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"
    -> "hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"), so that one scene is one shard group and one
    stored ``scene_id``. An id already written that way (R2R-CE's "mp3d/<scan>/<scan>.glb") is kept as is."""
    relative = Path(os.path.normpath(scene_path)).relative_to(os.path.normpath(scenes_root))
    return relative.as_posix()


def _check_stays_under_root(root: Path, scene_id: str) -> None:
    """InputError when ``scene_id`` (an episode file's, untrusted) names a file outside ``root`` by itself: an
    absolute path or one whose ".." climb above the root. Symlinks under the root are the user's own layout
    (a scenes folder linking to meshes kept elsewhere) and are followed."""
    path = PurePosixPath(scene_id)
    climbs_out = posixpath.normpath(scene_id).split("/")[0] == ".."
    if path.is_absolute() or PureWindowsPath(scene_id).drive or climbs_out:
        raise InputError(root, "scene_id", f"scene {scene_id!r} leads outside the scenes root; a scene id is a "
                                           "path relative to inputs.scenes_root")


def scene_name(scene_id: str) -> str:
    """The bare scene name of a scene id: its file name without ".basis.glb" / ".glb" and without HM3D's
    "<nnnnn>-" folder prefix ("hm3d/train/00800-TEEsavR23oF/TEEsavR23oF.basis.glb" -> "TEEsavR23oF")."""
    name = PurePosixPath(scene_id).name
    for suffix in SCENE_FILE_SUFFIXES:
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    match = HM3D_FOLDER.fullmatch(name)
    return match[2] if match else name


def _scene_index(root: Path, rebuild: bool = False) -> dict[str, list[Path]]:
    """Scene name -> the scene files found for it below ``root`` (see ``resolve_scene_path``), built once per
    root and again when a name is missing (files may have been added since)."""
    key = str(root.resolve())
    if rebuild or key not in _SCENE_INDEXES:
        index: dict[str, list[Path]] = {}
        for folder in _folders(root, SCENE_SEARCH_DEPTH):
            match = HM3D_FOLDER.fullmatch(folder.name)
            name = match[2] if match else folder.name
            scene_file = next((folder / f"{name}{suffix}" for suffix in SCENE_FILE_SUFFIXES
                               if (folder / f"{name}{suffix}").is_file()), None)
            if scene_file is not None:
                index.setdefault(name, []).append(scene_file)
        _SCENE_INDEXES[key] = index
    return _SCENE_INDEXES[key]


def _folders(root: Path, depth: int):
    """The folders 1..``depth`` levels below ``root`` (symbolic links followed), in sorted order."""
    try:
        children = sorted(entry for entry in root.iterdir() if entry.is_dir() and not entry.name.startswith("."))
    except OSError:
        return
    for child in children:
        yield child
        if depth > 1:
            yield from _folders(child, depth - 1)


@functools.lru_cache(maxsize=SCENE_CACHE_SIZE)
def _cached_scene(path: str, mtime_ns: int, up_axis: str) -> Scene:
    folder = scene_cache.cache_folder()
    if folder is not None and Path(path).suffix.lower() in GLTF_SUFFIXES:
        return _mapped_scene(Path(path), up_axis, folder)
    scene = load_scene(path, up_axis)
    for part in scene.parts:
        for array in (part.vertices, part.faces, part.color, part.vertex_colors, part.uv, part.texture,
                      *(part.texture_mips or ())):
            if array is not None:
                array.setflags(write=False)
    return scene


def mip_chain(texture: np.ndarray, own_levels=()) -> tuple[np.ndarray, ...]:
    """Levels 1.. of ``texture``'s (H, W, 3) uint8 mip pyramid down to 1 x 1, read-only, as OpenGL has them
    after an upload of the file's ``own_levels`` (``MeshPart.texture_mips``) and glGenerateMipmap: the file's
    own levels where it has them, below those halvings of level 0 (each halving level k's width and height,
    rounded down, at least 1 texel, with a box filter)."""
    own = tuple(np.ascontiguousarray(level, dtype=np.uint8) for level in own_levels)
    if len(own) == max(texture.shape[:2]).bit_length() - 1:  # the file has every level down to 1 x 1
        return own
    levels = []
    level = texture
    while level.shape[0] > 1 or level.shape[1] > 1:
        size = (max(1, level.shape[1] // 2), max(1, level.shape[0] // 2))
        # INTER_AREA at an exact halving is the 2 x 2 box mean; an odd edge is area-weighted.
        level = cv2.resize(level, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], 3)
        level.setflags(write=False)
        levels.append(level)
    return own + tuple(levels[len(own):])


_PART_ARRAYS = ("vertices", "faces", "color", "vertex_colors", "uv", "texture")


def _mapped_scene(path: Path, up_axis: str, folder: Path) -> Scene:
    """The scene of a glTF file from its decoded-scene cache entry, which is written first when missing or
    not whole (by one process at a time: the others wait for it and map what it wrote)."""
    _up_axis_rotation(path, up_axis)
    _check_mesh_file(path)
    entry = scene_cache.entry_path(folder, _decoded_from(path, up_axis))
    arrays, description = scene_cache.cached_arrays(entry, lambda: _scene_arrays(load_scene(path, up_axis)))
    return _scene_from_arrays(arrays, description, str(path), entry)


def _decoded_from(path: Path, up_axis: str) -> dict:
    """What a glTF file's decoded arrays depend on: the file and the files it refers to (path, size,
    modification time), the up axis, the code that decodes them (dataforge's version and the sha256 of the
    modules, which a source tree's version does not tell apart) and the versions of the decoding libraries."""
    from . import __version__

    files = {}
    for file in (path, *referenced_files(path)):
        try:
            stat = file.stat()
            files[str(file)] = [stat.st_size, stat.st_mtime_ns]
        except (OSError, ValueError):  # ValueError: a name holding a NUL
            files[str(file)] = None  # load_scene reports it
    return {"files": files, "up_axis": up_axis, "dataforge": [__version__, _decoder_code()],
            "libraries": _decoder_versions()}


@functools.cache
def _decoder_code() -> str:
    """sha256 of the modules whose code makes a scene's arrays (this one, gltf, gltf_samplers)."""
    from . import gltf, gltf_samplers

    digest = hashlib.sha256()
    for module in (sys.modules[__name__], gltf, gltf_samplers):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()


@functools.cache
def _decoder_versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    versions = {"numpy": np.__version__, "opencv": cv2.__version__}
    for distribution in ("Pillow", "opengl_basisu", "DracoPy", "meshopt"):
        try:
            versions[distribution] = version(distribution)
        except PackageNotFoundError:
            versions[distribution] = None
    return versions


def _scene_arrays(scene: Scene) -> tuple[dict[str, np.ndarray], dict]:
    """A scene as named arrays (each part's, and every textured part's ``mip_chain``) and a JSON description."""
    arrays, parts = {}, []
    for index, part in enumerate(scene.parts):
        for name in _PART_ARRAYS:
            if getattr(part, name) is not None:
                arrays[f"{index}.{name}"] = getattr(part, name)
        chain = () if part.texture is None else mip_chain(part.texture, part.texture_mips or ())
        arrays.update((f"{index}.mip{level}", mip) for level, mip in enumerate(chain, start=1))
        parts.append({"name": part.name, "sampler": part.texture_sampler, "own_mips": len(part.texture_mips or ()),
                      "mip_levels": len(chain)})
    return arrays, {"parts": parts}


def _scene_from_arrays(arrays: dict[str, np.ndarray], description: dict, path: str, entry: Path) -> Scene:
    parts = []
    for index, spec in enumerate(description["parts"]):
        chain = tuple(arrays[f"{index}.mip{level}"] for level in range(1, spec["mip_levels"] + 1))
        parts.append(MeshPart(**{name: arrays.get(f"{index}.{name}") for name in _PART_ARRAYS},
                              name=spec["name"], texture_sampler=spec["sampler"],
                              texture_mips=list(chain[:spec["own_mips"]]) or None, mip_levels=chain or None))
    return Scene(parts=parts, path=path, cache_entry=entry)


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


def _check_mesh_file(path: Path) -> None:
    if not path.is_file():
        raise InputError(path, "mesh", "mesh file not found")
    if path.stat().st_size == 0:
        raise InputError(path, "mesh", "the mesh file is empty")


def _read_trimesh_scene(path: Path) -> trimesh.Scene:
    resolver = _RecordingResolver(path)
    try:
        with _watch_failed_images() as failed_images:
            loaded = trimesh.load(path, force="scene", process=False, resolver=resolver)
        error = None
    except Exception as err:  # trimesh raises anything from ValueError to IndexError on a broken file
        loaded, error, failed_images = None, err, None
    if resolver.failed:
        name, reason = resolver.failed[0]
        raise InputError(path, referenced_file_field(name),
                         f"referenced file {name!r} ({path.parent / name}): {reason}")
    if error is not None:
        raise InputError(path, "mesh", f"cannot read the mesh: {type(error).__name__}: {error}")
    if failed_images.count:
        raise InputError(path, "texture", f"{failed_images.count} texture image(s) do not decode")
    return loaded


def _check_indices(path, vertices: np.ndarray, faces: np.ndarray) -> None:
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(path, "mesh", "face indices out of range of the vertex list")
    if not np.all(np.isfinite(vertices)):
        raise InputError(path, "mesh", "non-finite vertex coordinates")


class _Material(NamedTuple):
    """What a part takes from its material: ``rgb`` (3,) uint8 base colour, ``levels`` the texture's (H, W, 3)
    uint8 RGB levels (level 0 first; None when untextured), ``sampler`` its glTF sampler (None: not glTF)."""

    name: str
    rgb: np.ndarray
    levels: list | None = None
    sampler: dict | None = None


class _Surface(NamedTuple):
    """One geometry's triangles in its node's frame (``transform`` (4, 4) to the file's world frame) and where
    its colour comes from (``kind`` "texture", "vertex" or "flat"; ``material`` None: no material)."""

    key: tuple
    kind: str
    material: _Material | None
    vertices: np.ndarray
    faces: np.ndarray
    transform: np.ndarray
    attributes: dict


def _gltf_surfaces(path: Path):
    """The surfaces of a glTF file; the colour source follows the same order as ``_trimesh_surface``'s."""
    primitives, materials = read_gltf(path)
    for primitive in primitives:
        material = None if primitive.material is None else materials[primitive.material]
        attributes = {}
        if material is not None and material.texture is not None and primitive.uv is not None:
            kind, attributes = "texture", {"uv": primitive.uv}
        elif primitive.colors is not None:
            colours = primitive.colors if material is None else _tint(primitive.colors, material.rgb)
            kind, attributes = "vertex", {"vertex_colors": colours}
        else:
            kind = "flat"
        if material is None:
            own = _Material("vertex_colors" if kind == "vertex" else "default", GLTF_DEFAULT_RGB)
        else:
            texture = material.texture if kind == "texture" else None
            own = _Material(material.name, material.rgb, texture and texture.levels, texture and texture.sampler)
        yield _Surface((kind, primitive.material), kind, own, primitive.positions, primitive.faces,
                       primitive.transform, attributes)


def _trimesh_surfaces(path: Path):
    tri_scene = _read_trimesh_scene(path)
    materials: dict[tuple, _Material] = {}
    for node in tri_scene.graph.nodes_geometry:
        transform, geometry_name = tri_scene.graph[node]
        mesh = tri_scene.geometry[geometry_name]
        if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces):
            yield _trimesh_surface(mesh, np.asarray(transform, dtype=np.float64), materials)


def _trimesh_surface(mesh: trimesh.Trimesh, transform: np.ndarray, materials: dict) -> _Surface:
    """Texture beats vertex colours beats the flat material colour, as documented on ``MeshPart``.
    ``materials`` caches each trimesh material's conversion, so a texture is decoded once."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals) and visual.material is not None:
        material = visual.material
        if _material_image(material) is not None and visual.uv is not None and len(visual.uv) == len(vertices):
            kind, attributes = "texture", {"uv": visual.uv}
        else:
            colours = visual.vertex_attributes.get("color")
            kind, attributes = "flat", {}
            if colours is not None and len(colours) == len(vertices):
                kind = "vertex"
                attributes = {"vertex_colors": _tint(np.asarray(colours)[:, :3], _base_colour(material))}
        key = (kind, id(material))
        if key not in materials:
            materials[key] = _trimesh_material(material, kind == "texture")
        return _Surface(key, kind, materials[key], vertices, faces, transform, attributes)
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        return _Surface(("vertex", None), "vertex", None, vertices, faces, transform,
                        {"vertex_colors": np.asarray(visual.vertex_colors)[:, :3]})
    if kind == "face":  # unmerge so each corner carries its face's colour
        corners = np.repeat(np.asarray(visual.face_colors)[:, :3], 3, axis=0)
        return _Surface(("vertex", None), "vertex", None, vertices[faces].reshape(-1, 3),
                        np.arange(3 * len(faces)).reshape(-1, 3), transform, {"vertex_colors": corners})
    return _Surface(("flat", None), "flat", None, vertices, faces, transform, {})


def _trimesh_material(material, textured: bool) -> _Material:
    levels = [np.asarray(_material_image(material).convert("RGB"))] if textured else None
    return _Material(material.name or "", _base_colour(material), levels)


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

    def __init__(self, kind: str, material: _Material | None):
        if material is None:
            self.name, self.colour = ("vertex_colors" if kind == "vertex" else "default"), DEFAULT_RGB
            levels, self.sampler = None, None
        else:
            self.name, self.colour = material.name, material.rgb
            levels, self.sampler = (material.levels, material.sampler) if kind == "texture" else (None, None)
        self.levels = None if levels is None else [_tint(level, self.colour) for level in levels]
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
        texture = None if self.levels is None else self.levels[0]
        if texture is not None:
            colour = _mean_rgb(texture)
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
            texture=texture,
            name=self.name,
            texture_mips=self.levels[1:] if self.levels is not None and len(self.levels) > 1 else None,
            texture_sampler=self.sampler,
        )
