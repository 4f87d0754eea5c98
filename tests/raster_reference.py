"""A reference rasteriser for the tests: pyrender (OpenGL through EGL, Mesa's llvmpipe on a CPU), unlit.

OpenGL filters textures as habitat-sim does (glGenerateMipmap pyramids, GL_LINEAR_MIPMAP_LINEAR unless the
sampler says otherwise), so it is what the ray caster's texture level of detail is measured against. pyrender
always renders into a 4x multisampled framebuffer; here its samples are set to 0 (a plain framebuffer, one
sample at each pixel centre), as habitat-sim renders and as the ray caster casts. scripts/setup.sh installs
the system libraries (libegl1, libegl-mesa0, libgl1, libgl1-mesa-dri); when EGL cannot start, the tests that
use this fail with pyrender's error rather than skip.

Image metrics shared by those tests are here too.
"""
from __future__ import annotations

import math
import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pyrender  # noqa: E402
import pyrender.renderer  # noqa: E402
import trimesh  # noqa: E402
from OpenGL import GL  # noqa: E402

from dataforge.geometry import Camera, View  # noqa: E402
from dataforge.gltf_samplers import TextureSampler  # noqa: E402
from dataforge.scenes import Scene  # noqa: E402

DISTANCE_BANDS_M = ((0.0, 2.0), (2.0, 4.0), (4.0, 8.0), (8.0, math.inf))


def _single_sample_storage(target, samples, internal_format, width, height):
    GL.glRenderbufferStorageMultisample(target, 0, internal_format, width, height)


pyrender.renderer.glRenderbufferStorageMultisample = _single_sample_storage


def gl_sampler(sampler: TextureSampler) -> pyrender.Sampler:
    """The pyrender (OpenGL enum) sampler of a dataforge ``TextureSampler``."""
    return pyrender.Sampler(**sampler.gl_enums())


def scene_from_parts(scene: Scene) -> pyrender.Scene:
    """The pyrender scene of dataforge ``scene``'s parts: textured (with each part's sampler), vertex-coloured
    or flat, every triangle two-sided."""
    out = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0])
    for part in scene.parts:
        attributes = {}
        if part.texture is not None:
            texture = pyrender.Texture(source=np.ascontiguousarray(part.texture), source_channels="RGB",
                                       sampler=gl_sampler(part.sampler))
            material = pyrender.MetallicRoughnessMaterial(baseColorTexture=texture, doubleSided=True)
            attributes["texcoord_0"] = part.uv
        else:
            material = pyrender.MetallicRoughnessMaterial(doubleSided=True, baseColorFactor=(
                [1.0, 1.0, 1.0, 1.0] if part.vertex_colors is not None else [*(part.color / 255.0), 1.0]))
            if part.vertex_colors is not None:
                attributes["color_0"] = part.vertex_colors / 255.0
        out.add(pyrender.Mesh([pyrender.Primitive(positions=part.vertices, indices=part.faces, material=material,
                                                  **attributes)]))
    return out


def scene_from_file(path, samplers: dict[str, TextureSampler]) -> pyrender.Scene:
    """The pyrender scene of a Y-up mesh file as trimesh reads it, placed by pyrender from trimesh's scene graph
    (not by dataforge's loader); the texture of material ``name`` gets ``samplers[name]`` (trimesh drops glTF
    samplers; default ``TextureSampler()``), every triangle is two-sided and opaque."""
    loaded = trimesh.load(path, force="scene", process=False)
    out = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0])
    for node in loaded.graph.nodes_geometry:
        pose, name = loaded.graph[node]
        geometry = loaded.geometry[name]
        mesh = pyrender.Mesh.from_trimesh(geometry, smooth=False)
        sampler = samplers.get(getattr(geometry.visual.material, "name", None), TextureSampler())
        for primitive in mesh.primitives:
            primitive.material.doubleSided = True
            primitive.material.alphaMode = "OPAQUE"
            if primitive.material.baseColorTexture is not None:
                primitive.material.baseColorTexture.sampler = gl_sampler(sampler)
        out.add(mesh, pose=pose)
    return out


def render_reference(scene: pyrender.Scene, views: list[View]) -> np.ndarray:
    """(N, H, W, 3) uint8 unlit RGB of ``views`` (one shared ``Camera``), black where nothing is drawn."""
    camera: Camera = views[0].camera
    node = scene.add(pyrender.PerspectiveCamera(yfov=math.radians(camera.vfov_deg),
                                                aspectRatio=camera.width / camera.height, znear=0.01, zfar=1000.0))
    renderer = pyrender.OffscreenRenderer(camera.width, camera.height)
    try:
        images = []
        for view in views:
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = view.rotation, view.origin
            scene.set_pose(node, pose)
            rgb, _ = renderer.render(scene, flags=pyrender.RenderFlags.FLAT)
            images.append(rgb[..., :3])
        return np.stack(images)
    finally:
        renderer.delete()
        scene.remove_node(node)


def psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio of two uint8 arrays of values, dB."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(255.0 ** 2 / mse)


def local_std(rgb: np.ndarray, size: int = 7) -> np.ndarray:
    """(N, H, W) float64 standard deviation of the grey level (mean of R, G, B) in each size x size window."""
    grey = rgb.astype(np.float64).mean(axis=-1)
    out = np.empty(grey.shape)
    for i, image in enumerate(grey):
        mean = cv2.blur(image, (size, size), borderType=cv2.BORDER_REFLECT)
        square = cv2.blur(image * image, (size, size), borderType=cv2.BORDER_REFLECT)
        out[i] = np.sqrt(np.maximum(square - mean * mean, 0.0))
    return out


def interior(hit: np.ndarray, margin: int) -> np.ndarray:
    """(N, H, W) mask of hit pixels at least ``margin`` pixels from any miss and from the image border."""
    kernel = np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)
    out = np.stack([cv2.erode(mask.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
                    for mask in hit]).astype(bool)
    return out


def band_masks(depth: np.ndarray, valid: np.ndarray) -> dict[tuple[float, float], np.ndarray]:
    """``valid`` pixels split by z-depth band (``DISTANCE_BANDS_M``, metres)."""
    return {band: valid & (depth >= band[0]) & (depth < band[1]) for band in DISTANCE_BANDS_M}
