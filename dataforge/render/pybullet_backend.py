"""Software-rasterising renderer: pybullet's TinyRenderer, headless, in its own DIRECT client.

Each MeshPart becomes its own bodies (a multi-material mesh loaded as one visual shape would show the first
material's texture everywhere), split into chunks below pybullet's per-shape limits. How TinyRenderer is made
to match the ray-cast backend:

* Unlit: ambient coefficient 1, diffuse and specular 0, no shadow; the pixel is then exactly texture x rgbaColor.
* Two-sided: TinyRenderer always culls back faces (VISUAL_SHAPE_DOUBLE_SIDED does not reach it), so every
  triangle is added a second time with reversed winding (``double_sided=False`` turns this off).
* Pixel centres: TinyRenderer samples at integer pixel coordinates; the projection is shifted by half a pixel
  so pixel (row, col) shows the ray through its centre, like ``Camera.ray_directions``.
* Textures: sampled nearest-texel at full resolution with repeat wrap: TinyRenderer has no filtering, no
  mipmaps and no other wrap modes, so it ignores the texture's sampler and aliases on distant surfaces where
  the ray caster filters. ``supersample`` (as raycast's: k x k samples per pixel, box-filtered RGB, depth of
  the pixel centre) reduces both that and edge aliasing.
* Vertex colours: TinyRenderer interpolates only uv, so they are baked into a texture atlas. Each pair of
  triangles gets an r x r texel cell, one triangle in each half, and every texel holds the barycentric
  interpolation of the triangle's vertex colours at the texel centre. The cell size r (2..64) is the largest
  that keeps a chunk's atlas within about 1 M texels, so large triangles get fine gradients and dense scans
  get a few texels per triangle.
* Depth: TinyRenderer loses every triangle with a vertex exactly in the camera's z = 0 plane (and can spin
  for seconds on such input); when a vertex lies within 0.1 mm of that plane the eye is moved a millimetre
  along the view axis and the depth corrected by the same amount.
"""
from __future__ import annotations

import math
import os
import tempfile
from typing import Iterator, Sequence

import cv2
import numpy as np
import pybullet as p

from ..errors import InputError
from ..geometry import Camera, View
from ..scenes import MeshPart, Scene
from . import shared_camera
from .shading import check_part, check_supersample, is_textured, supersampled, to_uint8

# pybullet refuses visual shapes of more than 131072 vertices or 524288 indices. Chunks of this many faces stay
# below both even with 3 vertices per face (vertex-colour chunks) and every face doubled (two-sided).
MAX_CHUNK_FACES = 131072 // 3
ATLAS_TEXELS = 1024 * 1024
EYE_PLANE_CLEARANCE = 1e-4  # metres
EYE_NUDGE = 1e-3  # metres


class PybulletRenderer:
    """Renderer for one scene. ``near`` and ``far`` (metres) bound the depth range; nothing nearer than
    ``near`` or farther than ``far`` is drawn. ``supersample``: k renders each view at k times its width and
    height and box-filters the RGB (misses count as black); depth is the pixel centres' (for even k from a
    second render at the view's own size)."""

    name = "pybullet"
    device = "pybullet tinyrenderer cpu"

    def __init__(self, scene: Scene, near: float = 0.01, far: float = 1000.0, double_sided: bool = True,
                 supersample: int = 1):
        for index in range(len(scene.parts)):
            check_part(scene, index)
        self.near, self.far = float(near), float(far)
        if not 0.0 < self.near < self.far:
            raise InputError("", "renderer.settings.near", f"need 0 < near < far, got near={near}, far={far}")
        self.double_sided = bool(double_sided)
        self.supersample = check_supersample(supersample)
        self._client = p.connect(p.DIRECT)
        self._vertices = (np.concatenate([part.vertices for part in scene.parts]).astype(np.float32)
                          if scene.parts else np.zeros((0, 3), np.float32))
        with tempfile.TemporaryDirectory(prefix="dataforge-pybullet-") as texture_dir:
            for index, part in enumerate(scene.parts):
                self._add_part(part, os.path.join(texture_dir, f"part{index}"))

    @classmethod
    def check_available(cls) -> str:
        """The device string; pybullet is imported with this module and needs no system libraries."""
        return cls.device

    def render(self, views: Sequence[View]) -> tuple[np.ndarray, np.ndarray]:
        """RGB (N, H, W, 3) uint8 and z-depth (N, H, W) float32 metres (0 = no hit) for views of one camera."""
        def render_at(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
            rgb = np.zeros((len(views), camera.height, camera.width, 3), np.uint8)
            depth = np.zeros((len(views), camera.height, camera.width), np.float32)
            for i, view in enumerate(views):
                rgb[i], depth[i] = self._render_view(view, camera)
            return rgb, depth

        return supersampled(render_at, shared_camera(views), self.supersample)

    def close(self) -> None:
        if self._client is not None:
            p.disconnect(physicsClientId=self._client)
            self._client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        if getattr(self, "_client", None) is not None and p is not None:
            self.close()

    def _render_view(self, view: View, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8 and z-depth (H, W) float32 of ``camera`` placed where ``view`` is."""
        projection = _column_major(projection_matrix(camera, self.near, self.far))
        forward_shift = self._eye_shift(view)
        eye = view.origin + forward_shift * -view.rotation[:, 2]
        _, _, rgba, buffer, segmentation = p.getCameraImage(
            camera.width, camera.height, _column_major(View(eye, view.rotation, camera).world_to_camera()), projection,
            shadow=0, lightAmbientCoeff=1.0, lightDiffuseCoeff=0.0, lightSpecularCoeff=0.0,
            renderer=p.ER_TINY_RENDERER, physicsClientId=self._client)
        hit = np.asarray(segmentation).reshape(camera.height, camera.width) >= 0
        buffer = np.asarray(buffer, np.float64).reshape(camera.height, camera.width)
        z = self.far * self.near / (self.far - (self.far - self.near) * buffer) + forward_shift
        rgb = np.asarray(rgba, np.uint8).reshape(camera.height, camera.width, 4)[..., :3]
        return np.where(hit[..., None], rgb, 0), np.where(hit, z, 0.0).astype(np.float32)

    def _eye_shift(self, view: View) -> float:
        """How far to move the eye forward (metres) so that no vertex lies in the camera's z = 0 plane."""
        back = view.rotation[:, 2].astype(np.float32)
        z = self._vertices @ back - np.float32(view.origin @ back)
        for step in range(64):
            shift = EYE_NUDGE * ((step + 1) // 2) * (-1) ** step  # 0, -1, +1, -2, +2 ... mm
            if not len(z) or np.abs(z + np.float32(shift)).min() >= EYE_PLANE_CLEARANCE:
                return shift
        return 0.0

    def _add_part(self, part: MeshPart, texture_stem: str) -> None:
        if is_textured(part):
            texture = self._load_texture(part.texture, texture_stem + ".png")
            for faces in _face_chunks(len(part.faces)):
                vertices, local_faces, uv = _compact(part.vertices, part.faces[faces], part.uv)
                body = self._add_body(vertices, local_faces, uv, (1.0, 1.0, 1.0))
                p.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=self._client)
        elif part.vertex_colors is not None:
            for k, faces in enumerate(_face_chunks(len(part.faces))):
                corners = part.faces[faces]
                atlas, uv = bake_vertex_colors(part.vertex_colors[corners])
                body = self._add_body(part.vertices[corners].reshape(-1, 3),
                                      np.arange(corners.size, dtype=np.int32).reshape(-1, 3), uv, (1.0, 1.0, 1.0))
                texture = self._load_texture(atlas, f"{texture_stem}-{k}.png")
                p.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=self._client)
        else:
            rgb = tuple(np.asarray(part.color, np.float64) / 255.0)
            for faces in _face_chunks(len(part.faces)):
                vertices, local_faces, _ = _compact(part.vertices, part.faces[faces], None)
                self._add_body(vertices, local_faces, np.zeros((len(vertices), 2), np.float32), rgb)

    def _add_body(self, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, rgb: tuple) -> int:
        if self.double_sided:
            faces = np.concatenate([faces, faces[:, ::-1]])
        # The normals only feed the (disabled) lighting, but must be unit vectors or the shader yields NaN.
        normals = np.zeros((len(vertices), 3))
        normals[:, 2] = 1.0
        shape = p.createVisualShape(p.GEOM_MESH, vertices=vertices.tolist(), indices=faces.ravel().tolist(),
                                    uvs=uv.tolist(), normals=normals.tolist(), rgbaColor=list(rgb) + [1.0],
                                    physicsClientId=self._client)
        return p.createMultiBody(baseMass=0, baseVisualShapeIndex=shape, physicsClientId=self._client)

    def _load_texture(self, image: np.ndarray, path: str) -> int:
        if not cv2.imwrite(path, cv2.cvtColor(np.ascontiguousarray(image, np.uint8), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise OSError(f"could not write a texture to {path}")
        texture = p.loadTexture(path, physicsClientId=self._client)
        if texture < 0:
            raise OSError(f"pybullet could not load the texture {path}")
        return texture


def projection_matrix(camera: Camera, near: float, far: float) -> np.ndarray:
    """(4, 4) OpenGL projection of ``camera``, shifted half a pixel so TinyRenderer, which samples at integer
    pixel coordinates, samples pixel centres. Row-major."""
    matrix = camera.gl_projection(near, far)
    matrix[:2, 2] = 1.0 / camera.width, 1.0 / camera.height
    return matrix


def bake_vertex_colors(corner_colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bake per-corner colours (F, 3, 3) uint8 into an atlas (H, W, 3) uint8 and per-corner uv (3F, 2) float32.

    Triangles 2k and 2k+1 share cell k: the first covers the cell's lower-left half with legs of r-1 texels,
    the second the upper-right half, and the diagonal row of texels between them belongs to neither, so
    nearest-texel sampling never picks up the neighbour's colours.
    """
    n_faces = len(corner_colors)
    n_cells = max(1, -(-n_faces // 2))
    r = int(np.clip(math.isqrt(ATLAS_TEXELS // n_cells), 2, 64))
    columns = math.ceil(math.sqrt(n_cells))
    rows = -(-n_cells // columns)
    leg = r - 1
    # Texel centres of one cell, (r*r,), a = column and b = row counted from the cell's bottom.
    b, a = np.divmod(np.arange(r * r), r)
    upper = a + b >= r
    s = np.where(upper, r - (a + 0.5), a + 0.5) / leg
    t = np.where(upper, r - (b + 0.5), b + 0.5) / leg
    bary = np.clip(np.stack([1.0 - s - t, s, t], axis=1), 0.0, None)
    bary = (bary / bary.sum(axis=1, keepdims=True)).astype(np.float32)

    colors = np.zeros((n_cells * 2, 3, 3), np.float32)
    colors[:n_faces] = corner_colors
    colors[n_faces:] = colors[n_faces - 1] if n_faces else 0
    pairs = colors.reshape(n_cells, 2, 3, 3)
    cells = np.empty((n_cells, r * r, 3), np.float32)
    for half, texels in enumerate((~upper, upper)):
        cells[:, texels] = np.einsum("ckx,tk->ctx", pairs[:, half], bary[texels])
    grid = np.zeros((rows * columns, r, r, 3), np.uint8)
    grid[:n_cells] = to_uint8(cells).reshape(n_cells, r, r, 3)
    atlas_up = grid.reshape(rows, columns, r, r, 3).transpose(0, 2, 1, 3, 4).reshape(rows * r, columns * r, 3)

    cell = np.arange(n_faces) // 2
    origin = np.stack([cell % columns, cell // columns], axis=1).astype(np.float32) * r
    lower_corners = np.array([[0, 0], [leg, 0], [0, leg]], np.float32)
    upper_corners = np.array([[r, r], [r - leg, r], [r, r - leg]], np.float32)
    corners = np.where((np.arange(n_faces) % 2 == 1)[:, None, None], upper_corners, lower_corners)
    uv = (origin[:, None, :] + corners) / np.array([columns * r, rows * r], np.float32)
    return np.ascontiguousarray(atlas_up[::-1]), uv.reshape(-1, 2).astype(np.float32)


def _face_chunks(n_faces: int) -> Iterator[slice]:
    for start in range(0, n_faces, MAX_CHUNK_FACES):
        yield slice(start, min(start + MAX_CHUNK_FACES, n_faces))


def _compact(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None):
    """The vertices (and uv) ``faces`` use, and ``faces`` re-indexed into them."""
    used, local_faces = np.unique(faces, return_inverse=True)
    local_faces = local_faces.reshape(faces.shape).astype(np.int32)
    return vertices[used], local_faces, (uv[used].astype(np.float32) if uv is not None else None)


def _column_major(matrix: np.ndarray) -> list[float]:
    """pybullet takes 4x4 matrices as 16 floats in column-major (OpenGL) order."""
    return matrix.T.ravel().tolist()
