"""A textured room written as glTF by hand, plainly or with the compression extensions, using the real
encoders (DracoPy, meshopt, Basis Universal through alktx2), for tests that compare each against the plain one.

The room is 6 x 3 x 5 m (x from -3 to 3, y from 0 to 3, z from -2.5 to 2.5), seen from inside: walls and
floor are one textured primitive whose uv run 0.5 per metre (the texture repeats every 2 m), the ceiling a
second, flat-coloured primitive. Every face is a grid of 0.5 m quads, so there are vertices to quantise.
"""
from __future__ import annotations

import io
import json
import math
import struct

import numpy as np
from PIL import Image

ROOM_MIN, ROOM_MAX = np.array([-3.0, 0.0, -2.5]), np.array([3.0, 3.0, 2.5])
QUAD_M = 0.5
UV_PER_M = 0.5
CEILING_RGBA = [0.8, 0.6, 0.2, 1.0]


def room_texture(size: int = 128) -> np.ndarray:
    """(size, size, 3) uint8: coloured checks with soft gradients, the kind of image Basis compresses as photos."""
    y, x = np.mgrid[0:size, 0:size] / size
    checks = ((np.floor(x * 4) + np.floor(y * 4)) % 2)[..., None]
    gradient = np.stack([x, y, 1.0 - x * y], axis=-1)
    return np.round(255 * (0.25 + 0.5 * checks * gradient + 0.25 * gradient)).astype(np.uint8)


def png_bytes(rgb: np.ndarray) -> bytes:
    stream = io.BytesIO()
    Image.fromarray(rgb).save(stream, format="PNG")
    return stream.getvalue()


def ktx2_bytes(rgb: np.ndarray, codec: str = "uastc") -> bytes:
    """KTX2 with a full mip chain, encoded by Basis Universal's encoder (the alktx2 package) at quality 90 and
    effort 1 of 10 (higher efforts take seconds and change the error by less than one level)."""
    import alktx2

    return alktx2.encode_bytes_to_ktx2(png_bytes(rgb), mime="png", codec=codec, quality=90, effort=1, mipmaps=True,
                                       threads=1)


def _grid_face(origin, axis_u, axis_v, length_u: float, length_v: float):
    """Vertices, uv (glTF convention) and inward faces of one wall as a grid of QUAD_M quads."""
    nu, nv = round(length_u / QUAD_M), round(length_v / QUAD_M)
    a, b = np.meshgrid(np.linspace(0.0, length_u, nu + 1), np.linspace(0.0, length_v, nv + 1), indexing="ij")
    points = np.asarray(origin) + a.reshape(-1, 1) * axis_u + b.reshape(-1, 1) * axis_v
    uv = np.stack([a.reshape(-1), b.reshape(-1)], axis=1) * UV_PER_M
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    corner = (i * (nv + 1) + j).reshape(-1)
    faces = np.concatenate([np.stack([corner, corner + nv + 1, corner + nv + 2], 1),
                            np.stack([corner, corner + nv + 2, corner + 1], 1)])
    return points, uv, faces


def room_geometry():
    """(walls_and_floor, ceiling), each (positions (V, 3) float32, uv (V, 2) float32, indices (F*3,) uint32)."""
    (x0, y0, z0), (x1, y1, z1) = ROOM_MIN, ROOM_MAX
    ex, ey, ez = np.eye(3)
    walls = [((x0, y0, z0), ex, ez, x1 - x0, z1 - z0),     # floor
             ((x0, y0, z0), ey, ex, y1 - y0, x1 - x0),     # back wall (z = z0)
             ((x0, y0, z1), ex, ey, x1 - x0, y1 - y0),     # front wall
             ((x0, y0, z0), ez, ey, z1 - z0, y1 - y0),     # left wall
             ((x1, y0, z0), ey, ez, y1 - y0, z1 - z0)]     # right wall
    ceiling = [((x0, y1, z0), ez, ex, z1 - z0, x1 - x0)]

    def merged(faces_spec):
        points, uvs, indices, count = [], [], [], 0
        for spec in faces_spec:
            p, uv, f = _grid_face(*spec)
            points.append(p)
            uvs.append(uv)
            indices.append(f + count)
            count += len(p)
        return (np.concatenate(points).astype(np.float32), np.concatenate(uvs).astype(np.float32),
                np.concatenate(indices).reshape(-1).astype(np.uint32))

    return merged(walls), merged(ceiling)


def texture_transform(uv: np.ndarray, offset, rotation: float, scale) -> np.ndarray:
    """uv (glTF convention) mapped as KHR_texture_transform maps them: translate @ rotate @ scale."""
    cos, sin = math.cos(rotation), math.sin(rotation)
    scaled = uv * np.asarray(scale)
    rotated = np.stack([cos * scaled[:, 0] + sin * scaled[:, 1], -sin * scaled[:, 0] + cos * scaled[:, 1]], 1)
    return (rotated + np.asarray(offset)).astype(np.float32)


class GlbWriter:
    """Collects a glTF document and its binary chunk; ``view``/``accessor`` append to them."""

    def __init__(self):
        self.binary = bytearray()
        self.json = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": 0}], "bufferViews": [],
                     "accessors": [], "meshes": [], "nodes": [], "scenes": [{"nodes": []}], "scene": 0,
                     "materials": [], "textures": [], "images": [], "samplers": []}

    def blob(self, data: bytes) -> tuple[int, int]:
        """Append ``data`` 4-byte aligned; returns (offset, length) in buffer 0."""
        self.binary.extend(b"\0" * (-len(self.binary) % 4))
        offset = len(self.binary)
        self.binary.extend(data)
        self.json["buffers"][0]["byteLength"] = len(self.binary)
        return offset, len(data)

    def view(self, data: bytes, **extra) -> int:
        offset, length = self.blob(data)
        self.json["bufferViews"].append({"buffer": 0, "byteOffset": offset, "byteLength": length, **extra})
        return len(self.json["bufferViews"]) - 1

    def accessor(self, array: np.ndarray, view: int | None, kind: str, **extra) -> int:
        component = {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125, np.dtype(np.uint16): 5123}[array.dtype]
        spec = {"componentType": component, "count": len(array), "type": kind, **extra}
        if view is not None:
            spec["bufferView"] = view
        if kind == "VEC3":
            spec.update(min=array.min(axis=0).tolist(), max=array.max(axis=0).tolist())
        self.json["accessors"].append(spec)
        return len(self.json["accessors"]) - 1

    def use(self, extension: str, required: bool = True) -> None:
        for key in ("extensionsUsed",) + (("extensionsRequired",) if required else ()):
            names = self.json.setdefault(key, [])
            if extension not in names:
                names.append(extension)

    def glb(self) -> bytes:
        document = json.dumps(self.json).encode()
        document += b" " * (-len(document) % 4)
        binary = bytes(self.binary) + b"\0" * (-len(self.binary) % 4)
        length = 12 + 8 + len(document) + 8 + len(binary)
        return (struct.pack("<4sII", b"glTF", 2, length) + struct.pack("<II", len(document), 0x4E4F534A)
                + document + struct.pack("<II", len(binary), 0x004E4942) + binary)


def room_glb(image: bytes, *, ktx2: bool = False, geometry: str = "plain", transform: dict | None = None,
             baked_transform: dict | None = None, unlit: bool = False, draco_bits: int = 16) -> bytes:
    """The room as a glb.

    ``image``: the wall texture's file bytes (PNG, or KTX2 with ``ktx2=True``: KHR_texture_basisu).
    ``geometry``: "plain", "draco" (KHR_draco_mesh_compression, positions quantised to ``draco_bits`` bits,
    uv kept as floats) or "meshopt" (EXT_meshopt_compression on every geometry view).
    ``transform``: {offset, rotation, scale} stored as KHR_texture_transform with texCoord 1; the file's
    TEXCOORD_1 holds the room's uv and TEXCOORD_0 a decoy. ``baked_transform``: the same applied to the uv
    the file stores instead, so the two files show the same picture.
    """
    writer = GlbWriter()
    texture = {"sampler": 0}
    if ktx2:
        writer.use("KHR_texture_basisu")
        texture["extensions"] = {"KHR_texture_basisu": {"source": 0}}
    else:
        texture["source"] = 0
    writer.json["images"].append({"bufferView": writer.view(image), "mimeType": "image/ktx2" if ktx2 else "image/png"})
    writer.json["samplers"].append({"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497})
    writer.json["textures"].append(texture)
    base_texture = {"index": 0}
    baked = baked_transform or {}
    offset, rotation, scale = (baked.get("offset", (0.0, 0.0)), baked.get("rotation", 0.0),
                               baked.get("scale", (1.0, 1.0)))
    if transform is not None:
        writer.use("KHR_texture_transform")
        base_texture["extensions"] = {"KHR_texture_transform": {**transform, "texCoord": 1}}
    walls_material = {"name": "walls", "pbrMetallicRoughness": {"baseColorTexture": base_texture}}
    ceiling_material = {"name": "ceiling", "pbrMetallicRoughness": {"baseColorFactor": CEILING_RGBA}}
    if unlit:
        writer.use("KHR_materials_unlit")
        for material in (walls_material, ceiling_material):
            material["extensions"] = {"KHR_materials_unlit": {}}
    writer.json["materials"] += [walls_material, ceiling_material]

    primitives = []
    for material, (positions, uv, indices) in enumerate(room_geometry()):
        if transform is None:
            uv_sets = {"TEXCOORD_0": texture_transform(uv, offset, rotation, scale)}
        else:
            uv_sets = {"TEXCOORD_0": np.full_like(uv, 0.37), "TEXCOORD_1": uv}
        primitives.append(_primitive(writer, geometry, positions, uv_sets, indices, material, draco_bits))
    writer.json["meshes"].append({"name": "room", "primitives": primitives})
    writer.json["nodes"].append({"mesh": 0, "name": "room"})
    writer.json["scenes"][0]["nodes"].append(0)
    return writer.glb()


def _primitive(writer: GlbWriter, geometry: str, positions, uv_sets: dict, indices, material: int,
               draco_bits: int) -> dict:
    if geometry == "plain":
        attributes = {"POSITION": writer.accessor(positions, writer.view(positions.tobytes()), "VEC3")}
        for name, uv in uv_sets.items():
            attributes[name] = writer.accessor(uv, writer.view(uv.tobytes()), "VEC2")
        return {"attributes": attributes, "indices": writer.accessor(indices, writer.view(indices.tobytes()),
                                                                     "SCALAR"), "material": material}
    if geometry == "meshopt":
        return _meshopt_primitive(writer, positions, uv_sets, indices, material)
    if geometry == "draco":
        return _draco_primitive(writer, positions, uv_sets, indices, material, draco_bits)
    raise ValueError(geometry)


def _meshopt_primitive(writer: GlbWriter, positions, uv_sets, indices, material) -> dict:
    import meshopt

    writer.use("EXT_meshopt_compression")
    buffers = writer.json["buffers"]
    if len(buffers) == 1:  # the fallback buffer the compressed views stand in for: no data
        buffers.append({"byteLength": 0, "extensions": {"EXT_meshopt_compression": {"fallback": True}}})

    def compressed_view(array: np.ndarray, mode: str) -> int:
        stride = array.itemsize * (array.shape[1] if array.ndim == 2 else 1)
        offset, length = writer.blob(meshopt.encode_gltf_buffer(array, mode))
        fallback_offset = buffers[1]["byteLength"]
        buffers[1]["byteLength"] += array.nbytes
        view = {"buffer": 1, "byteOffset": fallback_offset, "byteLength": array.nbytes,
                "extensions": {"EXT_meshopt_compression": {"buffer": 0, "byteOffset": offset, "byteLength": length,
                                                           "byteStride": stride, "count": len(array),
                                                           "mode": mode}}}
        if mode == "ATTRIBUTES":
            view["byteStride"] = stride
        writer.json["bufferViews"].append(view)
        return len(writer.json["bufferViews"]) - 1

    attributes = {"POSITION": writer.accessor(positions, compressed_view(positions, "ATTRIBUTES"), "VEC3")}
    for name, uv in uv_sets.items():
        attributes[name] = writer.accessor(uv, compressed_view(uv, "ATTRIBUTES"), "VEC2")
    return {"attributes": attributes, "indices": writer.accessor(indices, compressed_view(indices, "TRIANGLES"),
                                                                 "SCALAR"), "material": material}


def _draco_primitive(writer: GlbWriter, positions, uv_sets, indices, material, bits: int) -> dict:
    import DracoPy

    writer.use("KHR_draco_mesh_compression")
    (uv_name, uv), *others = uv_sets.items()
    generic = {f"uv{k}": other for k, (_, other) in enumerate(others)}
    blob = DracoPy.encode(positions, indices.reshape(-1, 3), quantization_bits=bits, preserve_order=True,
                          tex_coord=uv.astype(np.float64), generic_attributes=generic or None)  # it takes float64 only
    decoded = DracoPy.decode(blob)
    ids = {attribute["attribute_type"]: attribute["unique_id"] for attribute in decoded.attributes
           if attribute["name"] is None}
    draco_attributes = {"POSITION": ids[int(DracoPy.AttributeType.POSITION)],
                        uv_name: ids[int(DracoPy.AttributeType.TEX_COORD)]}
    for k, (name, _) in enumerate(others):
        draco_attributes[name] = decoded.get_attribute_by_name(f"uv{k}")["unique_id"]
    attributes = {"POSITION": writer.accessor(positions, None, "VEC3")}
    for name, values in uv_sets.items():
        attributes[name] = writer.accessor(values, None, "VEC2")
    return {"attributes": attributes, "indices": writer.accessor(indices, None, "SCALAR"), "material": material,
            "extensions": {"KHR_draco_mesh_compression": {"bufferView": writer.view(blob),
                                                          "attributes": draco_attributes}}}
