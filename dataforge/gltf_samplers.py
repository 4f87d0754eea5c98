"""Texture samplers: how a texture is filtered and wrapped, read from a glTF file's ``samplers``.

trimesh loads glTF textures but drops their samplers, so they are read here from the file's JSON (the JSON
chunk of a .glb, or the .gltf file itself) and matched to materials by name. A texture without a sampler, and
any texture of another format (obj, ply), gets ``TextureSampler()``: trilinear mipmapping with repeat wrap,
what habitat-sim (Magnum's glTF importer) uses when a file says nothing.
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from .errors import InputError

Filter = Literal["nearest", "linear"]
MinFilter = Literal["nearest", "linear", "nearest_mipmap_nearest", "linear_mipmap_nearest",
                    "nearest_mipmap_linear", "linear_mipmap_linear"]
Wrap = Literal["repeat", "clamp_to_edge", "mirrored_repeat"]

# The OpenGL enums glTF samplers use.
GL_MAG_FILTERS = {9728: "nearest", 9729: "linear"}
GL_MIN_FILTERS = {**GL_MAG_FILTERS, 9984: "nearest_mipmap_nearest", 9985: "linear_mipmap_nearest",
                  9986: "nearest_mipmap_linear", 9987: "linear_mipmap_linear"}
GL_WRAPS = {10497: "repeat", 33071: "clamp_to_edge", 33648: "mirrored_repeat"}
GLB_MAGIC, GLB_JSON_CHUNK = b"glTF", 0x4E4F534A


@dataclass(frozen=True)
class TextureSampler:
    """OpenGL sampler state of one texture, in OpenGL's names (lower case, without ``GL_``).

    ``min_filter`` is the filter for minified texels: ``<texel filter>_mipmap_<level filter>``, or a plain
    ``nearest`` / ``linear`` that reads the full-resolution level only. ``wrap_s`` applies to u, ``wrap_t`` to v.
    """

    mag_filter: Filter = "linear"
    min_filter: MinFilter = "linear_mipmap_linear"
    wrap_s: Wrap = "repeat"
    wrap_t: Wrap = "repeat"

    @property
    def mipmapped(self) -> bool:
        return "_mipmap_" in self.min_filter


class MaterialSamplers:
    """The sampler of each textured material of one file, looked up by material name."""

    def __init__(self, path, by_name: dict[str, set[TextureSampler]]):
        self.path = path
        self.by_name = by_name

    def for_material(self, name: str) -> TextureSampler:
        """The sampler of the base colour texture of the material(s) called ``name`` ("" = unnamed).

        Raises InputError when materials of that name use different samplers: trimesh keeps no other link
        between a loaded material and the file's, so such a file cannot be shaded as it says.
        """
        everywhere = set().union(*self.by_name.values()) if self.by_name else set()
        samplers = everywhere if len(everywhere) == 1 else self.by_name.get(name, {TextureSampler()})
        if len(samplers) > 1:
            raise InputError(self.path, "materials", f"materials named {name!r} use different texture samplers; "
                                                     "give them distinct names")
        return next(iter(samplers))


def material_samplers(path) -> MaterialSamplers:
    """The texture samplers of the glTF / glb file ``path`` by material name; none for other formats.

    Raises InputError naming the field for a sampler value glTF does not define.
    """
    header = _gltf_json(Path(path))
    by_name: dict[str, set[TextureSampler]] = {}
    for index, material in enumerate(header.get("materials", [])):
        texture = material.get("pbrMetallicRoughness", {}).get("baseColorTexture")
        if texture is None:
            continue
        sampler = _texture_sampler(path, header, texture.get("index"), f"materials[{index}]")
        by_name.setdefault(material.get("name") or "", set()).add(sampler)
    return MaterialSamplers(path, by_name)


def _texture_sampler(path, header: dict, texture_index, where: str) -> TextureSampler:
    textures = header.get("textures", [])
    if not isinstance(texture_index, int) or not 0 <= texture_index < len(textures):
        raise InputError(path, f"{where}.baseColorTexture.index", f"no texture {texture_index!r} in the file")
    sampler_index = textures[texture_index].get("sampler")
    if sampler_index is None:
        return TextureSampler()
    samplers = header.get("samplers", [])
    if not isinstance(sampler_index, int) or not 0 <= sampler_index < len(samplers):
        raise InputError(path, f"textures[{texture_index}].sampler", f"no sampler {sampler_index!r} in the file")
    sampler = samplers[sampler_index]
    defaults = TextureSampler()
    values = {}
    for key, field, allowed in (("magFilter", "mag_filter", GL_MAG_FILTERS),
                                ("minFilter", "min_filter", GL_MIN_FILTERS),
                                ("wrapS", "wrap_s", GL_WRAPS), ("wrapT", "wrap_t", GL_WRAPS)):
        value = sampler.get(key)
        if value is None:
            values[field] = getattr(defaults, field)
        elif value in allowed:
            values[field] = allowed[value]
        else:
            raise InputError(path, f"samplers[{sampler_index}].{key}",
                             f"expected one of {', '.join(map(str, allowed))}, got {value!r}")
    return TextureSampler(**values)


def _gltf_json(path: Path) -> dict:
    """The JSON of a .gltf file or of a .glb file's first chunk; {} for other files."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".gltf":
            return json.loads(path.read_text(encoding="utf-8"))
        if suffix != ".glb":
            return {}
        with open(path, "rb") as f:
            magic, _, _, length, kind = struct.unpack("<4sIIII", f.read(20))
            if magic != GLB_MAGIC or kind != GLB_JSON_CHUNK:
                raise ValueError("not a glb file with a JSON chunk first")
            return json.loads(f.read(length))
    except (OSError, ValueError, struct.error) as err:
        raise InputError(path, "mesh", f"cannot read the glTF JSON: {err}") from None
