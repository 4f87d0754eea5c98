"""Texture samplers: how a texture is filtered and wrapped, from a glTF file's ``samplers`` (which
``dataforge.gltf`` keeps as ``MeshPart.texture_sampler``).

A texture without a sampler, and any texture of another format (obj, ply), gets ``TextureSampler()``:
trilinear mipmapping with repeat wrap, what habitat-sim (Magnum's glTF importer) uses when a file says nothing.
"""
from __future__ import annotations

from dataclasses import dataclass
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

    def gl_enums(self) -> dict[str, int]:
        """The OpenGL enums of this state under glTF's keys (``{"magFilter": 9729, ...}``), for an OpenGL
        texture's parameters."""
        enum = {name: value for table in (GL_MIN_FILTERS, GL_WRAPS) for value, name in table.items()}
        return {"magFilter": enum[self.mag_filter], "minFilter": enum[self.min_filter],
                "wrapS": enum[self.wrap_s], "wrapT": enum[self.wrap_t]}

    @classmethod
    def from_gltf(cls, sampler: dict) -> "TextureSampler":
        """The sampler state of a glTF ``samplers[i]`` object (``{"magFilter": 9728, ...}``; absent keys keep
        their defaults). InputError naming the key for a value glTF does not define."""
        defaults, values = cls(), {}
        for key, name, allowed in (("magFilter", "mag_filter", GL_MAG_FILTERS),
                                   ("minFilter", "min_filter", GL_MIN_FILTERS),
                                   ("wrapS", "wrap_s", GL_WRAPS), ("wrapT", "wrap_t", GL_WRAPS)):
            value = sampler.get(key)
            if value is None:
                values[name] = getattr(defaults, name)
            elif value in allowed:
                values[name] = allowed[value]
            else:
                raise InputError("", f"samplers.{key}", f"expected one of {', '.join(map(str, allowed))}, "
                                                        f"got {value!r}")
        return cls(**values)
