"""OpenGL rasterising renderer: moderngl on a headless EGL context, Mesa's llvmpipe on CPUs, the vendor's EGL
(NVIDIA's libEGL_nvidia, say) on GPUs, with the same code.

How it meets the contract that ``raycast`` sets (see render/__init__.py):

* Cameras: ``Camera.gl_projection``; OpenGL samples every pixel at its centre, so pixel (row, col) shows the ray
  ``Camera.ray_directions`` gives it. OpenGL counts rows from the bottom: images are flipped on read-back.
* Depth: each fragment's camera-frame z-depth in metres, interpolated perspective-correctly (exact on a
  triangle's plane), written to a float32 (R32F) colour target cleared to 0, so 0 means nothing was hit. The
  24-bit z-buffer only decides what is in front; ``near`` and ``far`` (metres) bound what is drawn.
* Colour: unlit, as shading.py defines it: the texture, the interpolated vertex colours or the flat colour,
  written to an 8-bit target (rounded to nearest). Textures are mipmapped (glGenerateMipmap) and sampled
  trilinearly with repeat wrap (GL_LINEAR_MIPMAP_LINEAR, GL_LINEAR, GL_REPEAT) unless the part's sampler
  (``MeshPart.sampler``) says otherwise, without anisotropic filtering; v = 0 is the image's bottom row, as in shading.py.
* Both faces of every triangle are drawn, unless ``cull_back_faces`` (for meshes whose counter-clockwise
  faces all face the viewer).
* Culling: rasterising costs time per triangle drawn, so each part's triangles are ordered along a Morton curve
  of their centroids and cut into chunks of ``CHUNK_FACES``, each with its bounding box and its own vertices.
  A view draws only the chunks whose boxes meet its frustum, nearest first; the box of each large chunk is
  first drawn as an occlusion query against the depth drawn so far, and the chunk only if some of the box
  shows (conditional rendering: no pixel changes, the hidden rooms of a house cost a box each).
* Batches: the views of one call are drawn one after another into one framebuffer, each read back at once.

Context: one per process, created on first use (so it is never inherited: a worker forked from a process
that holds one makes its own, and a Ray worker, a fresh process, too). llvmpipe cannot do that once the
parent's context runs rasteriser threads (the child would hang on the parent's dead threads): the context is
made with ``LP_NUM_THREADS`` = ``threads`` (default 0: rasterise in the calling thread, what one worker per core
wants), and a child of a process whose context is not of that kind gets an error instead of a hang.
``GLRenderer.check_available()`` starts a context in a separate process, so the process that calls it can still
fork workers.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import subprocess
import sys
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import InputError
from ..geometry import Camera, View
from ..gltf_samplers import TextureSampler
from ..scenes import Scene
from . import shared_camera
from .shading import check_part, check_supersample, is_textured, part_vertex_rgb, supersampled

try:
    import moderngl
except ImportError as err:
    raise InputError("", "renderer.name", f"the gl renderer needs moderngl ({err}); install it with "
                                          "pip install 'moderngl>=5.12,<6', or use renderer.name: raycast") from None

CHUNK_FACES = 4096  # triangles per culling chunk
OCCLUSION_MIN_FACES = 1024  # chunks of fewer triangles are drawn without an occlusion test
FIRST_WAVE = 8  # nearest chunks drawn before any occlusion test
BOX_MARGIN = 1e-3  # relative, and metres: an occlusion test's box is this much larger than its chunk's
GL_VERSION = 330
UPLOAD_ROWS = 64  # texture rows flipped and written at a time
_GL_TEXTURE_2D, _GL_TEXTURE_WRAP_S, _GL_TEXTURE_WRAP_T = 0x0DE1, 0x2802, 0x2803

_VERTEX_SHADER = """
#version 330
uniform mat4 world_to_camera;
uniform mat4 projection;
in vec3 position;
in vec3 surface;  // uv (textured parts) or RGB 0..255
out vec3 colour_attribute;
out float z_depth;
void main() {
    vec4 camera_position = world_to_camera * vec4(position, 1.0);
    z_depth = -camera_position.z;
    colour_attribute = surface;
    gl_Position = projection * camera_position;
}
"""
# The occlusion test: a chunk's box, drawn without writing colour or depth.
_BOX_VERTEX_SHADER = """
#version 330
uniform mat4 world_to_camera;
uniform mat4 projection;
uniform vec3 box_centre;
uniform vec3 box_half;
in vec3 corner;  // -1 or +1 on each axis
void main() {
    gl_Position = projection * (world_to_camera * vec4(box_centre + box_half * corner, 1.0));
}
"""
_BOX_FRAGMENT_SHADER = """
#version 330
layout(location = 0) out vec4 rgb;
void main() {
    rgb = vec4(0.0);
}
"""
# Counter-clockwise seen from outside, so that with back faces culled the box still shows its near side.
_BOX_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32)
_BOX_TRIANGLES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                           [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.uint32)
_FRAGMENT_SHADER = """
#version 330
uniform bool textured;
uniform sampler2D colour_texture;
in vec3 colour_attribute;
in float z_depth;
layout(location = 0) out vec4 rgb;
layout(location = 1) out float depth;
void main() {
    rgb = textured ? vec4(texture(colour_texture, colour_attribute.xy).rgb, 1.0)
                   : vec4(colour_attribute / 255.0, 1.0);
    depth = z_depth;
}
"""


class GLRenderer:
    """Renderer for one scene (see the module docstring for what it draws and how).

    ``near``, ``far``: metres; nothing nearer or farther is drawn. ``cull_back_faces``: skip triangles seen
    from behind (counter-clockwise = front), for meshes that allow it. ``threads``: llvmpipe's rasteriser
    threads (``LP_NUM_THREADS``), fixed per process by its first context; 0 rasterises in the calling thread.
    Ignored on a GPU. ``occlusion_culling``: skip chunks hidden behind nearer ones (changes no pixel).
    ``chunk_faces``: triangles per culling chunk. ``supersample``: k renders each view at k times its width and
    height and box-filters the RGB (misses count as black), as raycast's; depth is the pixel centres' (for even
    k from a second render at the view's own size). 1 (default) is one sample per pixel, as habitat-sim renders.
    """

    name = "gl"
    # Mesa's llvmpipe keeps threads and locks per process: a worker forked from a process that had a context
    # (a test run, a notebook) can hang in its first texture upload, so local workers are spawned instead.
    fork_safe = False

    def __init__(self, scene: Scene, near: float = 0.01, far: float = 1000.0, cull_back_faces: bool = False,
                 occlusion_culling: bool = True, threads: int = 0, chunk_faces: int = CHUNK_FACES,
                 supersample: int = 1):
        for index in range(len(scene.parts)):
            check_part(scene, index)
        self.near, self.far = float(near), float(far)
        if not 0.0 < self.near < self.far:
            raise InputError("", "renderer.settings.near",
                             f"need 0 < near < far, got near={near}, far={far}")
        self.threads = int(threads)
        if self.threads < 0:
            raise InputError("", "renderer.settings.threads",
                             f"expected 0 (the calling thread) or a count, got {threads}")
        if int(chunk_faces) < 1:
            raise InputError("", "renderer.settings.chunk_faces",
                             f"expected a positive count, got {chunk_faces}")
        self.supersample = check_supersample(supersample)
        self.cull_back_faces = bool(cull_back_faces)
        self.occlusion_culling = bool(occlusion_culling)
        self._mesh = SceneMesh.build(scene, int(chunk_faces))
        self._samplers = [part.sampler for part in scene.parts]
        self._gpu: _SceneResources | None = None

    @classmethod
    def check_available(cls) -> str:
        """The OpenGL renderer string (the device) this backend would use here; InputError naming the missing
        system package when no context can be started. The context is made in a separate process."""
        return probe_device()

    @property
    def device(self) -> str:
        """The OpenGL renderer string (GL_RENDERER) of this process's context, e.g. "llvmpipe (LLVM 15.0.6,
        256 bits)" or "NVIDIA A100-SXM4-40GB/PCIe/SSE2"."""
        return process_context(self.threads).device

    def render(self, views: Sequence[View]) -> tuple[np.ndarray, np.ndarray]:
        """RGB (N, H, W, 3) uint8 and z-depth (N, H, W) float32 metres (0 = no hit) for views of one camera."""
        def render_at(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
            rgb = np.empty((len(views), camera.height, camera.width, 3), np.uint8)
            depth = np.empty((len(views), camera.height, camera.width), np.float32)
            seen = views if camera == views[0].camera else [View(v.origin, v.rotation, camera) for v in views]
            self._resources().draw(self, seen, rgb, depth)
            return rgb, depth

        return supersampled(render_at, shared_camera(views), self.supersample)

    def close(self) -> None:
        if self._gpu is not None and self._gpu.pid == os.getpid():
            self._gpu.release()
        self._gpu = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _resources(self) -> _SceneResources:
        """This process's GL objects for the scene; a renderer used in a forked child builds its own."""
        if self._gpu is None or self._gpu.pid != os.getpid():
            self._gpu = _SceneResources(process_context(self.threads), self._mesh, self._samplers)
        return self._gpu


# --- the scene as vertex and index arrays, cut into culling chunks ------------------------------------------


@dataclass(frozen=True)
class SceneMesh:
    """The scene's triangles ready to upload, in culling chunks.

    vertices: (V, 6) float32: position (metres) and the colour attribute (uv for textured parts, RGB 0..255
    otherwise), chunk by chunk. faces: (F, 3) uint32 indices into ``vertices``, grouped by part and, within a
    part, by chunk.
    Chunk k covers faces ``chunk_start[k]:chunk_start[k + 1]`` of part ``chunk_part[k]`` and lies within the box
    ``chunk_centre[k] +- chunk_half[k]``. textures: per part, its (H, W, 3) uint8 image and the file's own mip
    levels below it (if any), the scene's own arrays (top row first; no copies: they may be memory-mapped from
    the decoded-scene cache, shared by every worker); None when untextured.
    """

    vertices: np.ndarray
    faces: np.ndarray
    chunk_start: np.ndarray
    chunk_part: np.ndarray
    chunk_centre: np.ndarray
    chunk_half: np.ndarray
    textures: list

    @staticmethod
    def build(scene: Scene, chunk_faces: int) -> SceneMesh:
        vertices, faces, starts, parts, lo, hi, textures = [], [], [0], [], [], [], []
        offset = face_count = 0
        for index, part in enumerate(scene.parts):
            attribute = np.zeros((len(part.vertices), 3), np.float32)
            if is_textured(part):
                attribute[:, :2] = part.uv
                textures.append([part.texture, *(part.texture_mips or [])])
            else:
                attribute[:] = part_vertex_rgb(part)
                textures.append(None)
            part_vertices = np.concatenate([part.vertices.astype(np.float32), attribute], axis=1)
            ordered = part.faces[morton_order(part.vertices[part.faces].mean(axis=1))]
            for start in range(0, len(ordered), chunk_faces):
                # Each chunk gets its own copy of the vertices it uses, so that a run of chunks indexes one
                # compact vertex range: llvmpipe shades every vertex between a draw's lowest and highest index.
                used, local = np.unique(ordered[start:start + chunk_faces], return_inverse=True)
                chunk_vertices = part_vertices[used]
                vertices.append(chunk_vertices)
                faces.append(local.reshape(-1, 3).astype(np.uint32) + np.uint32(offset))
                lo.append(chunk_vertices[:, :3].min(axis=0))
                hi.append(chunk_vertices[:, :3].max(axis=0))
                parts.append(index)
                face_count += len(faces[-1])
                starts.append(face_count)
                offset += len(used)
        lo, hi = np.array(lo, np.float64).reshape(-1, 3), np.array(hi, np.float64).reshape(-1, 3)
        return SceneMesh(
            vertices=np.concatenate(vertices) if vertices else np.zeros((0, 6), np.float32),
            faces=np.concatenate(faces) if faces else np.zeros((0, 3), np.uint32),
            chunk_start=np.array(starts, np.int64), chunk_part=np.array(parts, np.int64),
            chunk_centre=(lo + hi) / 2, chunk_half=(hi - lo) / 2, textures=textures)


def morton_order(points: np.ndarray) -> np.ndarray:
    """Indices that sort (N, 3) points along a Z-order (Morton) curve of their bounding box, 10 bits an axis,
    so that consecutive points lie close together."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    lo, span = points.min(axis=0), np.ptp(points, axis=0)
    cells = ((points - lo) / np.where(span > 0, span, 1.0) * 1023).astype(np.int64)
    code = np.zeros(len(points), np.int64)
    for bit in range(10):
        for axis in range(3):
            code |= ((cells[:, axis] >> bit) & 1) << (3 * bit + axis)
    return np.argsort(code, kind="stable")


def frustum_planes(view: View, near: float) -> np.ndarray:
    """(5, 4) world-frame planes (n, d) of the view's frustum (left, right, bottom, top, near): a point x is
    inside when n . x + d >= 0 for all five."""
    camera = view.camera
    half_w, half_h = camera.width / (2 * camera.focal), camera.height / (2 * camera.focal)
    normals = np.array([[1.0, 0.0, -half_w], [-1.0, 0.0, -half_w], [0.0, 1.0, -half_h], [0.0, -1.0, -half_h],
                        [0.0, 0.0, -1.0]])
    offsets = np.array([0.0, 0.0, 0.0, 0.0, -near])
    world = normals @ view.rotation.T
    return np.concatenate([world, (offsets - world @ view.origin)[:, None]], axis=1)


def boxes_in_frustum(planes: np.ndarray, centres: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """(C,) bool: which boxes ``centres +- halves`` (C, 3) are not wholly outside one of the ``planes``
    (conservative: a box beyond a frustum corner but within every plane counts as inside)."""
    reach = centres @ planes[:, :3].T + planes[:, 3] + halves @ np.abs(planes[:, :3]).T
    return (reach >= 0).all(axis=1)


def draw_order(mesh: SceneMesh, view: View, near: float) -> tuple[np.ndarray, np.ndarray]:
    """The chunks that meet the view's frustum, nearest to the eye first (drawn front to back, hidden fragments
    fail the depth test before they are shaded, and occlusion tests find their occluders drawn), and for each
    whether its box lies wholly beyond the near plane (only then can its box be drawn as an occlusion test)."""
    planes = frustum_planes(view, near)
    chunks = np.flatnonzero(boxes_in_frustum(planes, mesh.chunk_centre, mesh.chunk_half))
    centre, half = mesh.chunk_centre[chunks], mesh.chunk_half[chunks]
    gap = np.maximum(np.abs(centre - view.origin) - half, 0.0)
    order = np.argsort(np.einsum("ij,ij->i", gap, gap), kind="stable")
    normal, offset = planes[4, :3], planes[4, 3]
    beyond_near = centre @ normal + offset - occlusion_box_half(half) @ np.abs(normal) > 0.0
    return chunks[order], beyond_near[order]


def occlusion_box_half(half: np.ndarray) -> np.ndarray:
    """Half extents of a chunk's occlusion-test box: a little larger than the chunk's own box, so that the
    depth and coverage of the box's faces, rounded as the chunk's are, never lie behind the chunk's."""
    return half * (1 + BOX_MARGIN) + BOX_MARGIN


def occlusion_waves(count: int) -> list[tuple[int, int]]:
    """Slices of a view's ``count`` chunks, nearest first: the first FIRST_WAVE chunks are drawn untested (the
    depth buffer is still empty), then waves of doubling size are each tested at once, so that a view waits
    for occlusion query results only about log2(count) times (on llvmpipe each wait is a flush)."""
    waves, start, size = [], 0, FIRST_WAVE
    while start < count:
        waves.append((start, min(start + size, count)))
        start, size = start + size, 2 * size
    return waves


# --- the per-process context ---------------------------------------------------------------------------------


@dataclass
class _ProcessContext:
    pid: int
    context: moderngl.Context
    threads: int
    device: str

    @property
    def survives_fork(self) -> bool:
        """Whether a forked child may still make its own context: llvmpipe without rasteriser threads."""
        return self.device.startswith("llvmpipe") and self.threads == 0


_context: _ProcessContext | None = None


def process_context(threads: int) -> _ProcessContext:
    """This process's context, created on first use with llvmpipe's ``threads``."""
    global _context
    if _context is not None and _context.pid == os.getpid():
        if _context.threads != threads and _context.device.startswith("llvmpipe"):
            raise InputError("", "renderer.settings.threads",
                             f"this process's OpenGL context already runs llvmpipe with {_context.threads} threads; "
                             "it is fixed per process")
        return _context
    if _context is not None and not _context.survives_fork:
        raise InputError("", "renderer.name", f"the gl renderer cannot start in a process forked from one that "
                                              f"holds an OpenGL context on {_context.device!r} with "
                                              f"{_context.threads} threads: create gl renderers only in the "
                                              "workers (or use renderer.settings.threads: 0 on llvmpipe)")
    os.environ["LP_NUM_THREADS"] = str(threads)
    try:
        context = moderngl.create_standalone_context(backend="egl", require=GL_VERSION)
    except Exception as err:  # glcontext raises bare Exceptions
        raise InputError("", "renderer.name", start_error(str(err))) from None
    _context = _ProcessContext(os.getpid(), context, threads, context.info["GL_RENDERER"])
    return _context


_PROBE = (f"import moderngl; context = moderngl.create_standalone_context(backend='egl', require={GL_VERSION}); "
          "print(context.info['GL_RENDERER'])")


@functools.lru_cache(maxsize=1)
def probe_device() -> str:
    """GL_RENDERER of a context started in a child process (so this one holds none); InputError if none starts."""
    for library, package in (("EGL", "libegl1"), ("GL", "libgl1")):
        if ctypes.util.find_library(library) is None:
            raise InputError("", "renderer.name", f"the gl renderer cannot start: lib{library}.so.1 is missing "
                                                  f"(Debian/Ubuntu: apt-get install {package})")
    done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "LP_NUM_THREADS": "0"})
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines() or [f"exit status {done.returncode}"]
        raise InputError("", "renderer.name", start_error(lines[-1]))
    return done.stdout.strip()


def start_error(message: str) -> str:
    """One line for a context that did not start: glcontext's ``message`` and the system package to install."""
    if "libEGL" in message:
        hint = "install libegl1"
    elif "libGL" in message:
        hint = "install libgl1"
    elif "found 0 devices" in message:
        hint = ("no EGL driver: install libegl-mesa0 (CPU, Mesa) or the GPU driver's EGL library (NVIDIA: "
                "libnvidia-egl / libEGL_nvidia.so.0)")
    elif "eglInitialize" in message:
        hint = "the EGL driver did not initialise: install libgl1-mesa-dri and libgbm1 (Mesa llvmpipe)"
    else:
        hint = "install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 (Mesa llvmpipe) or a GPU driver's EGL"
    return f"the gl renderer cannot start an OpenGL {GL_VERSION // 100}.{GL_VERSION % 100 // 10} context " \
           f"through EGL ({message.removeprefix('Exception: ')}): {hint} (Debian/Ubuntu: apt-get install)"


# --- GL objects of one scene in one process -------------------------------------------------------------------


class _SceneResources:
    def __init__(self, process: _ProcessContext, mesh: SceneMesh, samplers: list[TextureSampler]):
        self.pid = process.pid
        self.mesh = mesh
        ctx = self.ctx = process.context
        self.program = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self.vbo = ctx.buffer(np.ascontiguousarray(mesh.vertices, np.float32).tobytes() or b"\0" * 24)
        self.ibo = ctx.buffer(np.ascontiguousarray(mesh.faces, np.uint32).tobytes() or b"\0" * 12)
        self.vao = ctx.vertex_array(self.program, [(self.vbo, "3f 3f", "position", "surface")],
                                    index_buffer=self.ibo, index_element_size=4)
        self.textures = [None if image is None else _texture(ctx, image, sampler, index)
                         for index, (image, sampler) in enumerate(zip(mesh.textures, samplers))]
        self.framebuffers: dict[tuple[int, int], moderngl.Framebuffer] = {}
        self.box_program = ctx.program(vertex_shader=_BOX_VERTEX_SHADER, fragment_shader=_BOX_FRAGMENT_SHADER)
        self.box_vbo = ctx.buffer(_BOX_CORNERS.tobytes())
        self.box_ibo = ctx.buffer(_BOX_TRIANGLES.tobytes())
        self.box_vao = ctx.vertex_array(self.box_program, [(self.box_vbo, "3f", "corner")],
                                        index_buffer=self.box_ibo, index_element_size=4)
        self.queries: list = []  # occlusion queries, one per chunk of a wave
        self._bound = None  # the part whose texture is bound
        faces = np.diff(mesh.chunk_start)
        # A box test costs a draw of 12 triangles and a wait for its result: worth it for large chunks only.
        self.testable = faces >= OCCLUSION_MIN_FACES
        self.first_face, self.face_count = mesh.chunk_start[:-1].tolist(), faces.tolist()
        self.part = mesh.chunk_part.tolist()
        self.box_centre = mesh.chunk_centre.astype(np.float32)
        self.box_half = occlusion_box_half(mesh.chunk_half).astype(np.float32)

    def draw(self, renderer: GLRenderer, views: Sequence[View], rgb: np.ndarray, depth: np.ndarray) -> None:
        """Render ``views`` (N of one camera) one after another in one framebuffer, each read back into ``rgb``
        (N, H, W, 3) and ``depth`` (N, H, W). (Drawn side by side instead, a view's interpolated colours would
        depend on its place in the framebuffer by a level here and there: window coordinates are float32.)"""
        camera = views[0].camera
        fbo = self._framebuffer(camera.width, camera.height)
        ctx = self.ctx
        fbo.use()
        ctx.enable(moderngl.DEPTH_TEST)
        if renderer.cull_back_faces:
            ctx.enable(moderngl.CULL_FACE)
        else:
            ctx.disable(moderngl.CULL_FACE)
        self.program["projection"].write(_column_major(camera.gl_projection(renderer.near, renderer.far)))
        self.program["colour_texture"].value = 0
        colour_rows = np.empty((camera.height, camera.width, 3), np.uint8)
        depth_rows = np.empty((camera.height, camera.width), np.float32)
        self.box_program["projection"].write(self.program["projection"].read())
        for k, view in enumerate(views):
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            world_to_camera = _column_major(view.world_to_camera())
            self.program["world_to_camera"].write(world_to_camera)
            self.box_program["world_to_camera"].write(world_to_camera)
            chunks, beyond_near = draw_order(self.mesh, view, renderer.near)
            tested = (beyond_near & self.testable[chunks]).tolist() if renderer.occlusion_culling \
                else [False] * len(chunks)
            self._bound = None
            for start, end in occlusion_waves(len(chunks)):
                wave = chunks[start:end].tolist()
                queries = self._box_tests(fbo, wave, tested[start:end] if start else [False] * len(wave))
                for chunk, query in zip(wave, queries):
                    self._draw_chunk(chunk, query)
            fbo.read_into(colour_rows, components=3, attachment=0, alignment=1)
            fbo.read_into(depth_rows, components=1, attachment=1, alignment=1, dtype="f4")
            rgb[k] = colour_rows[::-1]  # OpenGL's first row is the bottom one
            depth[k] = depth_rows[::-1]

    def _box_tests(self, fbo, chunks: list[int], tested: list[bool]) -> list:
        """Draw the (slightly enlarged) box of each chunk to be tested, writing neither colour nor depth, each
        counted by its own occlusion query; the query of each chunk (None if untested)."""
        queries = [None] * len(chunks)
        if not any(tested):
            return queries
        while len(self.queries) < len(chunks):
            self.queries.append(self.ctx.query(any_samples=True))
        centre, half = self.box_program["box_centre"], self.box_program["box_half"]
        fbo.color_mask, fbo.depth_mask = ((False,) * 4,) * 2, False
        for k, (chunk, test) in enumerate(zip(chunks, tested)):
            if test:
                centre.write(self.box_centre[chunk].tobytes())
                half.write(self.box_half[chunk].tobytes())
                with self.queries[k] as query:
                    self.box_vao.render(moderngl.TRIANGLES)
                queries[k] = query
        fbo.color_mask, fbo.depth_mask = ((True,) * 4,) * 2, True
        return queries

    def _draw_chunk(self, chunk: int, query) -> None:
        """Draw a chunk; with a query, only if a pixel of its box passed the depth test: the chunk lies inside its
        box, so otherwise every fragment of the chunk would fail it too."""
        part = self.part[chunk]
        if part != self._bound:
            texture = self.textures[part]
            self.program["textured"].value = texture is not None
            if texture is not None:
                texture.use(0)
            self._bound = part
        first, count = 3 * self.first_face[chunk], 3 * self.face_count[chunk]
        if query is None:
            self.vao.render(moderngl.TRIANGLES, vertices=count, first=first)
        else:
            with query.crender:
                self.vao.render(moderngl.TRIANGLES, vertices=count, first=first)

    def _framebuffer(self, width: int, height: int):
        """A framebuffer of an RGBA8 and an R32F target and a depth buffer, one per size."""
        key = (width, height)
        if key not in self.framebuffers:
            ctx = self.ctx
            self.framebuffers[key] = ctx.framebuffer(
                [ctx.renderbuffer((width, height), 4), ctx.renderbuffer((width, height), 1, dtype="f4")],
                ctx.depth_renderbuffer((width, height)))
        return self.framebuffers[key]

    def release(self) -> None:
        for fbo in self.framebuffers.values():
            for obj in (*fbo.color_attachments, fbo.depth_attachment, fbo):
                obj.release()
        for obj in [*filter(None, self.textures), self.vao, self.vbo, self.ibo, self.program, self.box_vao,
                    self.box_vbo, self.box_ibo, self.box_program]:  # (moderngl frees queries with the context)
            obj.release()
        self.framebuffers = {}


def _texture(ctx, levels: list[np.ndarray], sampler: TextureSampler, index: int):
    """A mipmapped texture of ``levels`` (level 0, then the file's own mip levels, if any; top row first)
    with the sampler's filters and wrap modes. glGenerateMipmap makes the levels the file does not have."""
    image = levels[0]
    height, width = image.shape[:2]
    limit = ctx.info["GL_MAX_TEXTURE_SIZE"]
    if max(height, width) > limit:
        raise InputError("", f"parts[{index}].texture", f"{width}x{height} exceeds this OpenGL's largest "
                                                        f"texture, {limit} px")
    texture = ctx.texture((width, height), 3, None, alignment=1)
    _upload_flipped(texture, image, 0)
    texture.build_mipmaps()
    for level, mip in enumerate(levels[1:], start=1):  # their sizes checked by check_part
        _upload_flipped(texture, mip, level)
    enums = sampler.gl_enums()
    texture.filter = (enums["minFilter"], enums["magFilter"])
    texture.use(0)
    _gl().glTexParameteri(_GL_TEXTURE_2D, _GL_TEXTURE_WRAP_S, enums["wrapS"])
    _gl().glTexParameteri(_GL_TEXTURE_2D, _GL_TEXTURE_WRAP_T, enums["wrapT"])
    return texture


def _upload_flipped(texture, image: np.ndarray, level: int) -> None:
    """Write ``image`` (H, W, 3) uint8, top row first, to mip ``level`` of ``texture`` bottom row first
    (OpenGL's order), ``UPLOAD_ROWS`` rows at a time: what is copied to flip it is a band, never the image."""
    height, width = image.shape[:2]
    for top in range(0, height, UPLOAD_ROWS):
        band = np.ascontiguousarray(image[top:top + UPLOAD_ROWS][::-1], np.uint8)
        texture.write(band, viewport=(0, height - top - len(band), width, len(band)), level=level, alignment=1)


@functools.lru_cache(maxsize=1)
def _gl():
    """libGL, for the one call moderngl does not wrap (mirrored-repeat wrap modes); glvnd dispatches it to
    the current (EGL) context."""
    return ctypes.CDLL(ctypes.util.find_library("GL"))


def _column_major(matrix: np.ndarray) -> bytes:
    return np.ascontiguousarray(matrix.T, np.float32).tobytes()
