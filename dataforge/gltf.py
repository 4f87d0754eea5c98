"""glTF 2.0 files (.glb, .gltf) read straight from their JSON and buffers, compression extensions included.

trimesh, which loads the other mesh formats, cannot decode KTX2 / Basis Universal textures (HM3D's
``.basis.glb``), EXT_meshopt_compression buffer views, KHR_texture_transform or a texture on a ``texCoord``
other than 0, and it drops an undecodable texture with only a debug message: hence this reader.

What it gives (``read_gltf``): the triangles of every mesh primitive the default scene instances, each with
its node's world matrix, and the materials they use. Frames and units are the file's (metres, Y up for glTF;
``scenes.load_scene`` applies the up axis). uv follow the trimesh convention that ``scenes.MeshPart``
documents: (0, 0) is the bottom-left corner of the image, i.e. v = 1 - glTF's v, taken after
KHR_texture_transform. Images are (H, W, 3) uint8 RGB, first row at the top, alpha dropped (rendering is
unlit and opaque).

Decoders of compressed data are optional packages (the ``hm3d`` extra), imported when a file needs them.

A scene file is untrusted input (downloaded, converted by someone else's tool): a file it names (``buffers[].uri``,
``images[].uri``) must be a regular file inside the scene file's folder, of at most MAX_FILE_BYTES, checked
before it is read; a ``data:`` URI holds at most MAX_FILE_BYTES too; the node graph must be a forest (no node
its own descendant, none with two parents) at most MAX_NODE_DEPTH deep; a texture at most MAX_TEXTURE_PIXELS
as its header declares it; an accessor's component type, type,
count, offset and stride are checked against its buffer view before anything is allocated, and a decoder's
output size (EXT_meshopt_compression) against its input. Each refusal is an InputError naming the file and the
JSON field (``scene.glb: nodes[3].children: node 3 is its own descendant``).
"""
from __future__ import annotations

import base64
import importlib
import io
import json
import math
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from stat import S_ISREG
from urllib.parse import unquote

import numpy as np
from PIL import Image

from .errors import InputError

# What each extension does here; any other one a file lists in extensionsRequired is refused.
SUPPORTED_EXTENSIONS = {
    "KHR_texture_basisu": "KTX2 / Basis Universal textures transcoded to RGB (package opengl_basisu), their "
                          "mip levels kept",
    "KHR_draco_mesh_compression": "Draco-compressed primitives decoded (package DracoPy)",
    "EXT_meshopt_compression": "meshoptimizer-compressed buffer views decoded (package meshopt)",
    "KHR_mesh_quantization": "integer positions and uvs, normalised or not",
    "KHR_texture_transform": "offset, rotation, scale and texCoord of the base colour texture, applied to the uvs",
    "KHR_materials_unlit": "accepted as it is: every surface is rendered unlit anyway",
    "KHR_materials_pbrSpecularGlossiness": "its diffuse factor and texture are the base colour",
    "EXT_texture_webp": "WebP textures decoded by Pillow",
}
EXTRA = "hm3d"  # the pyproject extra that installs the optional decoders
DECODER_PACKAGES = {  # extension -> (module, package on PyPI)
    "KHR_texture_basisu": ("opengl_basisu", "opengl_basisu"),
    "KHR_draco_mesh_compression": ("DracoPy", "DracoPy"),
    "EXT_meshopt_compression": ("meshopt", "meshopt"),
}
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tga", ".tif", ".tiff", ".webp", ".gif", ".ktx", ".ktx2",
                  ".basis"}

COMPONENT_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
                    5126: np.float32}
TYPE_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN = 4, 5, 6
GLB_MAGIC, JSON_CHUNK, BIN_CHUNK = b"glTF", 0x4E4F534A, 0x004E4942
MAX_SCENE_FILE_BYTES = 2 ** 32  # a glb's own length field is 32 bits
MAX_FILE_BYTES = 2 ** 31  # one referenced buffer or image file, or a data: URI (HM3D's largest glb: ~0.3 GB)
MAX_NODE_DEPTH = 256      # nesting of glTF nodes (real scenes: under 20)
MAX_DATALESS_BYTES = 1 << 26  # an accessor without a buffer view is allocated as zeros: at most this many bytes
MAX_MESHOPT_RATIO = 256   # decoded / compressed bytes of an EXT_meshopt_compression view (the codec's best: ~64)
MAX_BYTE_STRIDE = 252     # glTF 2.0: bufferView.byteStride is at most 252
MAX_TEXTURE_PIXELS = 1 << 26  # one texture's level 0 (8192 x 8192), from its header; HM3D's and MP3D's: <= 4096^2
KTX2_MAGIC = b"\xabKTX 20\xbb\r\n\x1a\n"
BASIS_MAGIC = b"sB"


@dataclass
class Texture:
    """A decoded base colour texture: ``levels`` (H, W, 3) uint8 RGB, level 0 first, then the file's own mip
    levels (KTX2) each half the size of the one before; ``sampler`` the glTF sampler object ({} = defaults)."""

    levels: list
    sampler: dict = field(default_factory=dict)


@dataclass
class Material:
    """``rgb`` (3,) uint8 base colour factor; ``texture`` read with ``TEXCOORD_<tex_coord>`` after the (3, 3)
    ``uv_transform`` (KHR_texture_transform, in glTF uv: origin at the image's top-left)."""

    name: str
    rgb: np.ndarray
    texture: Texture | None = None
    tex_coord: int = 0
    uv_transform: np.ndarray | None = None


@dataclass
class Primitive:
    """One primitive's triangles: ``positions`` (V, 3) float64 in its node's frame, ``transform`` (4, 4) that
    node's world matrix, ``faces`` (F, 3) int64, ``uv`` (V, 2) float64 of its material's texture or None,
    ``colors`` (V, 3) uint8 COLOR_0 or None, ``material`` an index into the materials or None."""

    positions: np.ndarray
    transform: np.ndarray
    faces: np.ndarray
    material: int | None
    uv: np.ndarray | None = None
    colors: np.ndarray | None = None


def read_gltf(path) -> tuple[list[Primitive], list[Material]]:
    """The triangle primitives of the default scene of a .glb / .gltf file and the materials they use.

    Raises InputError naming the file: field "extensionsRequired" for an extension not in
    SUPPORTED_EXTENSIONS, "mesh" / "texture" for a missing or broken buffer, image or referenced file, and the
    extension's name when its decoder package is not installed.
    """
    path = Path(path)
    try:
        document = _GltfFile(path)
        primitives = list(document.primitives())
        return primitives, [document.material(i) for i in range(len(document.json.get("materials", [])))]
    except InputError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, struct.error) as err:
        raise InputError(path, "mesh", f"cannot read the mesh: {type(err).__name__}: {err}") from None


def referenced_file_field(name: str) -> str:
    """The field a missing file that a mesh refers to is reported under: "texture", "material" or "mesh"."""
    suffix = PurePosixPath(name.strip()).suffix.lower()
    if suffix in IMAGE_SUFFIXES:
        return "texture"
    return "material" if suffix == ".mtl" else "mesh"


def referenced_files(path) -> list[Path]:
    """The files a .glb / .gltf file refers to (buffers and images by uri, data: URIs left out), from its JSON
    alone; [] when the JSON does not read (``read_gltf`` reports why)."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            start = handle.read(20)
            if start[:4] == GLB_MAGIC:
                length, kind = struct.unpack_from("<II", start, 12)
                if length > os.fstat(handle.fileno()).st_size:  # read(n) allocates n bytes before reading
                    return []  # read_gltf reports the file cut short
                document = json.loads(handle.read(length)) if kind == JSON_CHUNK else {}
            else:
                document = json.loads(start + handle.read())
        specs = [*document.get("buffers", []), *document.get("images", [])]
        uris = [spec["uri"] for spec in specs if isinstance(spec.get("uri"), str)]
    except (OSError, ValueError, struct.error, AttributeError, TypeError, RecursionError):
        return []
    return sorted({path.parent / unquote(uri) for uri in uris if not uri.startswith("data:")})


def decoder(extension: str, path):
    """The imported decoder module of ``extension``; InputError naming its package when it is missing."""
    module, package = DECODER_PACKAGES[extension]
    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(path, extension, f"decoding it needs the Python package {package}: "
                                          f"pip install '{package}' (or vln-dataforge[{EXTRA}])") from None


def uv_transform_matrix(transform: dict) -> np.ndarray:
    """(3, 3) KHR_texture_transform matrix: translation(offset) @ rotation(rotation rad) @ scale(scale),
    applied to column vectors (u, v, 1) in glTF uv."""
    ox, oy = transform.get("offset", (0.0, 0.0))
    sx, sy = transform.get("scale", (1.0, 1.0))
    angle = float(transform.get("rotation", 0.0))
    cos, sin = math.cos(angle), math.sin(angle)
    translation = np.array([[1.0, 0.0, ox], [0.0, 1.0, oy], [0.0, 0.0, 1.0]])
    rotation = np.array([[cos, sin, 0.0], [-sin, cos, 0.0], [0.0, 0.0, 1.0]])
    return translation @ rotation @ np.diag([sx, sy, 1.0])


def node_matrix(node: dict) -> np.ndarray:
    """(4, 4) local matrix of a glTF node: its column-major ``matrix``, else T @ R @ S of its
    ``translation``, ``rotation`` (quaternion [x, y, z, w]) and ``scale``."""
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
    x, y, z, w = node.get("rotation", (0.0, 0.0, 0.0, 1.0))
    rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    matrix = np.eye(4)
    matrix[:3, :3] = rotation * np.asarray(node.get("scale", (1.0, 1.0, 1.0)), dtype=np.float64)
    matrix[:3, 3] = node.get("translation", (0.0, 0.0, 0.0))
    return matrix


def as_float(values: np.ndarray, normalized: bool) -> np.ndarray:
    """float64 copy of accessor values, integers mapped to [0, 1] / [-1, 1] when ``normalized`` (glTF 3.11)."""
    if not normalized or values.dtype.kind == "f":
        return values.astype(np.float64)
    bits = 8 * values.dtype.itemsize
    if values.dtype.kind == "u":
        return values / float(2 ** bits - 1)
    return np.maximum(values / float(2 ** (bits - 1) - 1), -1.0)


def _is_index(value, length: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < length


def _check_node_forest(path, nodes: list) -> None:
    """InputError naming the field unless ``nodes`` form a forest at most MAX_NODE_DEPTH deep: children are
    node indices, no node has two parents or is its own descendant (glTF 2.0, 3.5.3). Linear in the nodes."""
    parent: dict[int, int] = {}
    for i, node in enumerate(nodes):
        children = node.get("children", [])
        if not isinstance(children, list):
            raise InputError(path, f"nodes[{i}].children", "expected a list of node indices")
        for child in children:
            if not _is_index(child, len(nodes)):
                raise InputError(path, f"nodes[{i}].children", f"{child!r} is not a node index (the file has "
                                                               f"{len(nodes)} nodes)")
            if child == i:
                raise InputError(path, f"nodes[{i}].children", f"node {i} is its own descendant")
            if child in parent:
                raise InputError(path, f"nodes[{i}].children", f"node {child} has two parents (nodes "
                                                               f"{parent[child]} and {i}); glTF nodes form trees")
            parent[child] = i
    depth: dict[int, int] = {}
    for start in range(len(nodes)):
        chain, on_chain, node = [], set(), start
        while node not in depth and node in parent:
            if node in on_chain:
                raise InputError(path, f"nodes[{parent[node]}].children", f"node {node} is its own descendant")
            chain.append(node)
            on_chain.add(node)
            node = parent[node]
        base = depth.get(node, 0)  # a root's depth is 0
        if base + len(chain) > MAX_NODE_DEPTH:
            raise InputError(path, "nodes", f"nested deeper than {MAX_NODE_DEPTH} levels (MAX_NODE_DEPTH)")
        for level, member in enumerate(reversed(chain), start=1):
            depth[member] = base + level


def triangle_faces(indices: np.ndarray, mode: int) -> np.ndarray:
    """(F, 3) int64 triangles of a triangle list, strip or fan (strip triangles alternate their winding back)."""
    indices = indices.astype(np.int64).reshape(-1)
    if mode == TRIANGLES:
        return indices[: len(indices) // 3 * 3].reshape(-1, 3)
    if len(indices) < 3:
        return np.zeros((0, 3), np.int64)
    if mode == TRIANGLE_FAN:
        return np.stack([np.full(len(indices) - 2, indices[0]), indices[1:-1], indices[2:]], axis=1)
    faces = np.stack([indices[:-2], indices[1:-1], indices[2:]], axis=1)
    faces[1::2] = faces[1::2][:, [1, 0, 2]]
    return faces


class _GltfFile:
    """One file's JSON and binary data, read on demand and kept (buffer views decoded once, images decoded
    once)."""

    def __init__(self, path: Path):
        self.path = path
        self.json, self.glb_binary = self._container()
        self._check_required()
        self._buffers: dict[int, bytes] = {}
        self._views: dict[int, bytes] = {}
        self._images: dict[int, list] = {}
        self._materials: dict[int, Material] = {}

    def _container(self) -> tuple[dict, bytes | None]:
        if self.path.stat().st_size > MAX_SCENE_FILE_BYTES:
            raise InputError(self.path, "mesh", f"the scene file is over {MAX_SCENE_FILE_BYTES} bytes "
                                                "(MAX_SCENE_FILE_BYTES)")
        data = self.path.read_bytes()
        if data[:4] != GLB_MAGIC:
            return self._parse_json(data), None
        version, length = struct.unpack_from("<II", data, 4)
        if version != 2:
            raise InputError(self.path, "mesh", f"cannot read the mesh: glb version {version}, expected 2")
        offset, document, binary = 12, None, None
        while offset + 8 <= min(length, len(data)):
            chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
            chunk = data[offset + 8: offset + 8 + chunk_length]
            if len(chunk) < chunk_length:
                raise InputError(self.path, "mesh", "cannot read the mesh: the glb file is cut short")
            if chunk_type == JSON_CHUNK and document is None:
                document = self._parse_json(chunk)
            elif chunk_type == BIN_CHUNK and binary is None:
                binary = chunk
            offset += 8 + chunk_length
        if document is None:
            raise InputError(self.path, "mesh", "cannot read the mesh: the glb file has no JSON chunk")
        return document, binary

    def _parse_json(self, data: bytes) -> dict:
        try:
            document = json.loads(data)
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise InputError(self.path, "mesh", f"cannot read the mesh: not glTF JSON ({err})") from None
        except RecursionError:
            raise InputError(self.path, "mesh", "cannot read the mesh: its JSON is nested too deeply") from None
        if not isinstance(document, dict) or not str(document.get("asset", {}).get("version", "")).startswith("2"):
            raise InputError(self.path, "mesh", "cannot read the mesh: not a glTF 2.0 document")
        return document

    def _check_required(self) -> None:
        for name in self.json.get("extensionsRequired", []):
            if name not in SUPPORTED_EXTENSIONS:
                raise InputError(self.path, "extensionsRequired", f"glTF extension {name} is not supported "
                                 f"(supported: {', '.join(sorted(SUPPORTED_EXTENSIONS))})")

    # ------------------------------------------------------------ binary data

    def _file(self, uri, field: str, json_field: str, min_bytes: int = 0) -> bytes:
        """The bytes of a data: URI or of the file ``uri`` names relative to the glTF file (``json_field``: where
        the JSON names it; ``field``: what a missing file is reported as), at least ``min_bytes`` long."""
        if not isinstance(uri, str):
            raise InputError(self.path, json_field, "expected a string")
        if uri.startswith("data:"):
            header, _, payload = uri.partition(",")
            if len(payload) > MAX_FILE_BYTES * 4 // 3 + 4:  # base64 is 4 characters per 3 bytes
                raise InputError(self.path, json_field, f"a data: URI of over {MAX_FILE_BYTES} bytes (MAX_FILE_BYTES)")
            try:
                data = base64.b64decode(payload) if header.endswith(";base64") else unquote(payload).encode()
            except ValueError as err:
                raise InputError(self.path, json_field, f"a data: URI that does not decode ({err})") from None
            self._long_enough(len(data), min_bytes, json_field)
            return data
        name = unquote(uri)
        target = self._inside_folder(name, json_field)
        try:
            stat = target.stat()
            if not S_ISREG(stat.st_mode):
                raise InputError(self.path, json_field, f"{name!r} is not a regular file")
            if stat.st_size > MAX_FILE_BYTES:
                raise InputError(self.path, json_field, f"{name!r} is {stat.st_size} bytes, over the "
                                                        f"{MAX_FILE_BYTES} a referenced file may hold (MAX_FILE_BYTES)")
            self._long_enough(stat.st_size, min_bytes, json_field)  # before it is read
            with open(target, "rb") as f:
                data = f.read(stat.st_size)  # read(n) allocates n bytes first: the size checked, not the cap
        except OSError as err:
            reason = "file not found" if isinstance(err, FileNotFoundError) else (err.strerror or str(err))
            raise InputError(self.path, referenced_file_field(name) if field == "mesh" else field,
                             f"referenced file {name!r} ({target}): {reason}") from None
        self._long_enough(len(data), min_bytes, json_field)
        return data

    def _inside_folder(self, name: str, json_field: str) -> Path:
        """The file ``name`` relative to the glTF file's folder; InputError when it leads outside the folder
        (absolute, "..", a symlink out, or a NUL, which names no file)."""
        if "\0" in name:
            raise InputError(self.path, json_field, f"{name!r} holds a NUL character, which names no file")
        folder = Path(os.path.realpath(self.path.parent))  # realpath: a symlink loop fails later, as unreadable
        pure = PurePosixPath(name)
        if pure.is_absolute() or PureWindowsPath(name).drive or \
                not Path(os.path.realpath(folder / name)).is_relative_to(folder):
            raise InputError(self.path, json_field, f"{name!r} leads outside the scene file's folder; a glTF file "
                                                    "may refer only to files beside or below it")
        return self.path.parent / name

    def _long_enough(self, size: int, min_bytes: int, json_field: str) -> None:
        if size < min_bytes:
            raise InputError(self.path, json_field, f"holds {size} bytes, fewer than the byteLength "
                                                    f"{min_bytes} its buffer declares")

    def buffer(self, index: int) -> bytes:
        if index not in self._buffers:
            spec = self._item("buffers", index)
            length = self._count(spec, "byteLength", f"buffers[{index}]", required=False)
            if "uri" in spec:
                data = self._file(spec["uri"], "mesh", f"buffers[{index}].uri", length)
            elif index == 0 and self.glb_binary is not None:
                data = self.glb_binary
            else:  # EXT_meshopt_compression's fallback buffer: its views are decoded from another one
                data = b""
            self._buffers[index] = data
        return self._buffers[index]

    def _item(self, array: str, index) -> dict:
        """``json[array][index]``, an object; InputError naming the field otherwise."""
        items = self.json.get(array)
        if not isinstance(index, int) or isinstance(index, bool) or not isinstance(items, list) or \
                not 0 <= index < len(items):
            raise InputError(self.path, array, f"no item {index!r} (the file has {len(items) if isinstance(items, list) else 0})")
        if not isinstance(items[index], dict):
            raise InputError(self.path, f"{array}[{index}]", "expected an object")
        return items[index]

    def _count(self, spec: dict, key: str, field: str, required: bool = True, default: int = 0) -> int:
        """A non-negative whole number at ``spec[key]``."""
        if key not in spec and not required:
            return default
        value = spec.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise InputError(self.path, f"{field}.{key}", f"expected a whole number >= 0, got {value!r}")
        return value

    def view(self, index: int) -> bytes:
        """The bytes of a buffer view, decoded when EXT_meshopt_compression compressed them."""
        if index not in self._views:
            spec = self._item("bufferViews", index)
            meshopt = spec.get("extensions", {}).get("EXT_meshopt_compression")
            if meshopt is not None:
                data = self._meshopt_view(meshopt, index)
            else:
                data = self._slice(spec, f"bufferViews[{index}]")
            self._views[index] = data
        return self._views[index]

    def _slice(self, spec: dict, field: str) -> bytes:
        buffer = self.buffer(spec["buffer"])
        start, length = self._count(spec, "byteOffset", field, required=False), self._count(spec, "byteLength", field)
        if start + length > len(buffer):
            raise InputError(self.path, field, f"bytes {start}..{start + length} lie past the end of buffer "
                             f"{spec['buffer']} ({len(buffer)} bytes)")
        return buffer[start: start + length]

    def _meshopt_view(self, spec: dict, index: int) -> bytes:
        meshopt = decoder("EXT_meshopt_compression", self.path)
        field = f"bufferViews[{index}].extensions.EXT_meshopt_compression"
        source = self._slice(spec, field)
        decoded = self._count(spec, "count", field) * self._count(spec, "byteStride", field)
        if decoded > MAX_MESHOPT_RATIO * len(source) + 1024:
            raise InputError(self.path, field, f"decodes {len(source)} bytes into {decoded}, over "
                                               f"{MAX_MESHOPT_RATIO} times as many (MAX_MESHOPT_RATIO)")
        try:
            rows = meshopt.decode_gltf_buffer(source, spec["count"], spec["byteStride"], spec["mode"],
                                              spec.get("filter", "NONE"))
        except (RuntimeError, ValueError) as err:
            raise InputError(self.path, f"bufferViews[{index}]", f"EXT_meshopt_compression data do not decode: "
                                                                 f"{err}") from None
        if spec["mode"] != "ATTRIBUTES":  # indices come back as numbers: store them as the view's index type
            rows = np.asarray(rows).astype(np.uint16 if spec["byteStride"] == 2 else np.uint32)
        return np.ascontiguousarray(rows).tobytes()

    def accessor(self, index: int) -> np.ndarray:
        """(count, width) values of an accessor in their component type (sparse substitutions applied)."""
        spec, field = self._item("accessors", index), f"accessors[{index}]"
        if spec.get("componentType") not in COMPONENT_DTYPES:
            raise InputError(self.path, f"{field}.componentType", f"{spec.get('componentType')!r} is not one of "
                                                                  f"{', '.join(map(str, COMPONENT_DTYPES))}")
        if spec.get("type") not in TYPE_WIDTHS:
            raise InputError(self.path, f"{field}.type", f"{spec.get('type')!r} is not one of "
                                                         f"{', '.join(TYPE_WIDTHS)}")
        dtype = np.dtype(COMPONENT_DTYPES[spec["componentType"]]).newbyteorder("<")
        width, count = TYPE_WIDTHS[spec["type"]], self._count(spec, "count", field)
        element = dtype.itemsize * width
        if "bufferView" in spec:
            view_spec = self._item("bufferViews", spec["bufferView"])
            stride = view_spec.get("byteStride") or element
            if not isinstance(stride, int) or not element <= stride <= max(element, MAX_BYTE_STRIDE):
                raise InputError(self.path, f"bufferViews[{spec['bufferView']}].byteStride",
                                 f"{stride!r} for elements of {element} bytes")
            offset = self._count(spec, "byteOffset", field, required=False)
            declared = self._count(view_spec, "byteLength", f"bufferViews[{spec['bufferView']}]")
            if count and offset + stride * (count - 1) + element > declared:  # before the view is read or decoded
                raise InputError(self.path, field, f"{count} elements reach past the end of its buffer view "
                                                   f"({declared} bytes)")
            view = self.view(spec["bufferView"])
            if count and offset + stride * (count - 1) + element > len(view):
                raise InputError(self.path, field, "reaches past the end of its buffer view")
            values = np.ndarray((count, width), dtype, buffer=view, offset=offset,
                                strides=(stride, dtype.itemsize)).copy()
        else:
            if count * element > MAX_DATALESS_BYTES:
                raise InputError(self.path, f"{field}.count", f"{count} elements without a buffer view, over the "
                                                              f"{MAX_DATALESS_BYTES} bytes allowed (MAX_DATALESS_BYTES)")
            values = np.zeros((count, width), dtype)
        sparse = spec.get("sparse")
        if sparse:
            where = sparse["indices"]
            rows = self._sparse_part(where, COMPONENT_DTYPES[where["componentType"]], 1, sparse["count"])
            values[rows.reshape(-1).astype(np.int64)] = self._sparse_part(sparse["values"], dtype, width,
                                                                          sparse["count"])
        return values

    def _sparse_part(self, spec: dict, dtype, width: int, count: int) -> np.ndarray:
        data = self.view(spec["bufferView"])
        return np.frombuffer(data, dtype=np.dtype(dtype).newbyteorder("<"), count=count * width,
                             offset=spec.get("byteOffset", 0)).reshape(count, width)

    # ------------------------------------------------------------ materials and images

    def material(self, index: int) -> Material:
        if index not in self._materials:
            self._materials[index] = self._read_material(index)
        return self._materials[index]

    def _read_material(self, index: int) -> Material:
        spec = self._item("materials", index)
        pbr = spec.get("pbrMetallicRoughness", {})
        factor, info = pbr.get("baseColorFactor", (1.0, 1.0, 1.0, 1.0)), pbr.get("baseColorTexture")
        specular_glossiness = spec.get("extensions", {}).get("KHR_materials_pbrSpecularGlossiness")
        if specular_glossiness is not None:
            factor = specular_glossiness.get("diffuseFactor", (1.0, 1.0, 1.0, 1.0))
            info = specular_glossiness.get("diffuseTexture")
        rgb = np.round(np.clip(np.asarray(factor, dtype=np.float64)[:3], 0.0, 1.0) * 255.0).astype(np.uint8)
        material = Material(name=spec.get("name", ""), rgb=rgb)
        if info is not None:
            transform = info.get("extensions", {}).get("KHR_texture_transform")
            material.texture = self.texture(info["index"])
            material.tex_coord = int(info.get("texCoord", 0))
            if transform is not None:
                material.tex_coord = int(transform.get("texCoord", material.tex_coord))
                material.uv_transform = uv_transform_matrix(transform)
        return material

    def texture(self, index: int) -> Texture:
        spec = self._item("textures", index)
        extensions = spec.get("extensions", {})
        source = spec.get("source")
        for name in ("KHR_texture_basisu", "EXT_texture_webp"):
            if name in extensions:
                source = extensions[name]["source"]
                break
        if source is None:
            raise InputError(self.path, f"textures[{index}]", "has no image source this reader can decode "
                             f"(its extensions: {', '.join(extensions) or 'none'})")
        sampler = self._item("samplers", spec["sampler"]) if "sampler" in spec else {}
        return Texture(levels=self.image(source), sampler=dict(sampler))

    def image(self, index: int) -> list:
        """The RGB levels of image ``index`` (one unless it is a KTX2 file with mip levels)."""
        if index not in self._images:
            spec = self._item("images", index)
            if "bufferView" in spec:
                data, name = self.view(spec["bufferView"]), f"images[{index}]"
            else:
                data, name = self._file(spec.get("uri"), "texture", f"images[{index}].uri"), str(spec["uri"])[:60]
            self._images[index] = self._decode_image(data, index, name)
        return self._images[index]

    def _decode_image(self, data: bytes, index: int, name: str) -> list:
        field = f"images[{index}]"
        if data[:12] == KTX2_MAGIC or data[:2] == BASIS_MAGIC:
            basisu = decoder("KHR_texture_basisu", self.path)
            try:
                texture = basisu.open(bytes(data))
                self._check_pixels(texture.width, texture.height, field, name)
                levels = texture.transcode_levels(basisu.Target.RGBA8)
            except (basisu.BasisuError, ValueError) as err:
                raise InputError(self.path, "texture", f"{field} ({name}) does not decode: {err}") from None
            return [np.ascontiguousarray(np.asarray(level.data)[..., :3]) for level in levels]
        try:
            with Image.open(io.BytesIO(data)) as image:  # the header only, until convert
                self._check_pixels(*image.size, field, name)
                return [np.asarray(image.convert("RGB"))]
        except InputError:
            raise
        except Exception as err:  # Pillow raises many kinds of errors on a broken image
            raise InputError(self.path, "texture", f"{field} ({name}) does not decode: "
                                                   f"{type(err).__name__}: {err}") from None

    def _check_pixels(self, width: int, height: int, field: str, name: str) -> None:
        """A texture's size as its header declares it, checked before it is decoded: a small file may declare
        gigapixels."""
        if width * height > MAX_TEXTURE_PIXELS:
            raise InputError(self.path, "texture", f"{field} ({name}) is {width} x {height} pixels, over the "
                                                   f"{MAX_TEXTURE_PIXELS} a texture may have (MAX_TEXTURE_PIXELS)")

    # ------------------------------------------------------------ geometry

    def primitives(self):
        """Every triangle primitive instanced by the default scene (or, without scenes, by the root nodes)."""
        nodes = self.json.get("nodes", [])
        if not isinstance(nodes, list) or not all(isinstance(node, dict) for node in nodes):
            raise InputError(self.path, "nodes", "expected a list of objects")
        _check_node_forest(self.path, nodes)
        scenes = self.json.get("scenes")
        if scenes:
            roots = self._item("scenes", self.json.get("scene", 0)).get("nodes", [])
            if not isinstance(roots, list) or not all(_is_index(root, len(nodes)) for root in roots):
                raise InputError(self.path, f"scenes[{self.json.get('scene', 0)}].nodes",
                                 f"expected node indices below {len(nodes)}")
        else:
            children = {child for node in nodes for child in node.get("children", [])}
            roots = [i for i in range(len(nodes)) if i not in children]
        stack = [(index, np.eye(4)) for index in reversed(roots)]
        while stack:
            index, parent = stack.pop()
            node = nodes[index]
            world = parent @ node_matrix(node)
            if "mesh" in node:
                for number, spec in enumerate(self._item("meshes", node["mesh"]).get("primitives", [])):
                    primitive = self._primitive(spec, world, f"meshes[{node['mesh']}].primitives[{number}]")
                    if primitive is not None:
                        yield primitive
            stack.extend((child, world) for child in reversed(node.get("children", [])))

    def _primitive(self, spec: dict, world: np.ndarray, field: str) -> Primitive | None:
        mode = spec.get("mode", TRIANGLES)
        if mode not in (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN):
            return None  # points and lines have no surface to render
        material_index = spec.get("material")
        material = None if material_index is None else self.material(material_index)
        wanted = ["POSITION", "COLOR_0"]
        if material is not None and material.texture is not None:
            wanted.append(f"TEXCOORD_{material.tex_coord}")
        attributes, indices = self._attributes(spec, [name for name in wanted if name in spec["attributes"]], field)
        positions = as_float(attributes["POSITION"], self._normalized(spec, "POSITION"))
        if indices is None:
            indices = np.arange(len(positions))
        primitive = Primitive(positions=positions, transform=world, faces=triangle_faces(indices, mode),
                              material=material_index)
        if "COLOR_0" in attributes:
            colours = as_float(attributes["COLOR_0"], self._normalized(spec, "COLOR_0"))[:, :3]
            primitive.colors = np.round(np.clip(colours, 0.0, 1.0) * 255.0).astype(np.uint8)
        uv_name = f"TEXCOORD_{material.tex_coord}" if material is not None else None
        if uv_name in attributes:
            uv = as_float(attributes[uv_name], self._normalized(spec, uv_name))
            if material.uv_transform is not None:
                uv = uv @ material.uv_transform[:2, :2].T + material.uv_transform[:2, 2]
            primitive.uv = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)
        return primitive

    def _normalized(self, spec: dict, name: str) -> bool:
        return bool(self.json["accessors"][spec["attributes"][name]].get("normalized", False))

    def _attributes(self, spec: dict, names: list, field: str) -> tuple[dict, np.ndarray | None]:
        """The raw values of the attributes ``names`` and the indices (None: not indexed) of a primitive."""
        draco = spec.get("extensions", {}).get("KHR_draco_mesh_compression")
        if draco is None:
            indices = self.accessor(spec["indices"]) if "indices" in spec else None
            return {name: self.accessor(spec["attributes"][name]) for name in names}, indices
        DracoPy = decoder("KHR_draco_mesh_compression", self.path)
        try:
            mesh = DracoPy.decode(bytes(self.view(draco["bufferView"])))
        except Exception as err:  # DracoPy raises its own exception types and ValueError on broken data
            raise InputError(self.path, f"{field}.extensions.KHR_draco_mesh_compression",
                             f"Draco data do not decode: {type(err).__name__}: {err}") from None
        by_id = {attribute["unique_id"]: attribute["data"] for attribute in mesh.attributes}
        attributes = {}
        for name in names:
            if name in draco["attributes"]:
                attributes[name] = np.asarray(by_id[draco["attributes"][name]]).reshape(len(mesh.points), -1)
            else:
                attributes[name] = self.accessor(spec["attributes"][name])
        return attributes, np.asarray(mesh.faces).reshape(-1)
