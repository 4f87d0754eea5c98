"""Panoramas around the agent: cubemap faces rendered as real pinhole views, full-sphere equirectangular images
ray-cast directly, and cv2.remap conversions between the two for images a user already has.

Faces
    ``FACE_NAMES`` = left, front, right, back: square 90-degree pinhole views turned +90, 0, -90 and 180
    degrees of yaw from the heading (a left turn is +yaw). ``CUBE_FACES`` adds "up" (pitched +90 degrees, its
    bottom edge meets the top of the front face) and "down" (pitched -90 degrees, its top edge meets the bottom
    of the front face). Face pixels carry z-depth, like every pinhole view.

Equirectangular (full sphere), the layout py360convert uses
    Pixel (i, j) of an H x W image is centred on longitude ``lon = 2 pi (j + 0.5) / W - pi`` (positive to the
    agent's right, so the heading lies between columns W/2 - 1 and W/2, the left face around column W/4) and
    latitude ``lat = pi/2 - pi (i + 0.5) / H`` (positive up). Its unit direction in the camera frame
    (+X right, +Y up, -Z forward) is ``(cos lat sin lon, sin lat, -cos lat cos lon)``: py360convert's frame
    with its +z (forward) as our -Z, so ``py360convert.e2c`` of our equirect gives our faces (its F, R, B, L,
    U, D are our front, right, back, left, up, down; it samples face pixels at slightly different positions,
    up to half a pixel apart at the face edges). Equirect pixels carry range: the Euclidean distance in metres
    from the sensor along the ray. 0 means no hit in both depth conventions.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Sequence

import cv2
import numpy as np

from .geometry import UP, Camera, Pose, View, agent_view, rotate_rows, rotation_y
from .render import RayCaster, Renderer, cast_pixel_rays

FACE_NAMES = ("left", "front", "right", "back")
CUBE_FACES = FACE_NAMES + ("up", "down")
# (yaw offset left of the heading, pitch up), radians.
_FACE_ANGLES = {
    "left": (math.pi / 2, 0.0),
    "front": (0.0, 0.0),
    "right": (-math.pi / 2, 0.0),
    "back": (math.pi, 0.0),
    "up": (0.0, math.pi / 2),
    "down": (0.0, -math.pi / 2),
}
_INTERPOLATIONS = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST}


def face_camera(face_size: int) -> Camera:
    """The square 90-degree camera of every cubemap face, ``face_size`` pixels wide."""
    if not isinstance(face_size, (int, np.integer)) or face_size < 1:
        raise ValueError(f"face_size must be a positive integer, got {face_size!r}")
    return Camera(int(face_size), int(face_size), 90.0)


def cubemap_views(pose: Pose, face_size: int, sensor_height: float,
                  faces: Sequence[str] = FACE_NAMES) -> list[View]:
    """One pinhole ``View`` per name in ``faces``, all from the sensor ``sensor_height`` metres above the agent."""
    faces = _check_faces(faces)
    camera = face_camera(face_size)
    return [agent_view(pose, camera, sensor_height, *_FACE_ANGLES[name]) for name in faces]


def render_cubemap(renderer: Renderer, pose: Pose, face_size: int, sensor_height: float,
                   faces: Sequence[str] = FACE_NAMES) -> tuple[np.ndarray, np.ndarray]:
    """RGB (N, S, S, 3) uint8 and z-depth (N, S, S) float32 metres of the faces, rendered exactly (no resampling)."""
    return renderer.render(cubemap_views(pose, face_size, sensor_height, faces))


def render_cubemaps(renderer: Renderer, poses: Sequence[Pose], face_size: int,
                    sensor_height: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """``render_cubemap`` of each pose, every face of every pose in one ``render`` call (a GPU backend casts
    them in one launch)."""
    if not poses:
        return []
    rgb, depth = renderer.render([view for pose in poses for view in cubemap_views(pose, face_size, sensor_height)])
    faces = len(FACE_NAMES)
    return [(rgb[i:i + faces], depth[i:i + faces]) for i in range(0, len(rgb), faces)]


@lru_cache(maxsize=8)
def equirect_directions(height: int, width: int) -> np.ndarray:
    """(H, W, 3) float32 unit ray directions through the equirect's pixel centres, camera frame (read-only)."""
    lon = (2.0 * math.pi) * (np.arange(width) + 0.5) / width - math.pi
    lat = math.pi / 2 - math.pi * (np.arange(height) + 0.5) / height
    cos_lat = np.cos(lat)[:, None]
    dirs = np.empty((height, width, 3), dtype=np.float32)
    dirs[..., 0] = cos_lat * np.sin(lon)[None, :]
    dirs[..., 1] = np.sin(lat)[:, None]
    dirs[..., 2] = -cos_lat * np.cos(lon)[None, :]
    dirs.setflags(write=False)
    return dirs


def equirect_rays(pose: Pose, height: int, width: int, sensor_height: float) -> tuple[np.ndarray, np.ndarray]:
    """World origins (H, W, 3) and unit directions (H, W, 3) float32 of the equirect seen from the sensor."""
    dirs = rotate_rows(equirect_directions(height, width).reshape(-1, 3), rotation_y(pose.yaw)).reshape(
        height, width, 3)
    origin = (pose.position + UP * sensor_height).astype(np.float32)
    return np.broadcast_to(origin, dirs.shape), dirs


def render_equirect(renderer: Renderer, pose: Pose, height: int, width: int, sensor_height: float,
                    face_size: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """RGB (H, W, 3) uint8 and range (H, W) float32 metres of the full-sphere panorama.

    Ray-cast directly when the renderer has ``cast_rays``, each ray's cone (for texture level of detail) as wide
    as the pixels' largest extent, the larger of pi / height and 2 pi / width radians; otherwise the six cube
    faces are rendered at ``face_size`` (default ``ceil(width / pi)``, which matches the equirect's resolution
    at the face centres) and resampled: RGB bilinearly, depth nearest after converting z-depth to range.
    """
    if isinstance(renderer, RayCaster):
        return cast_pixel_rays(renderer, *equirect_rays(pose, height, width, sensor_height),
                               max(math.pi / height, 2.0 * math.pi / width))
    face_size = face_size or math.ceil(width / math.pi)
    rgb, depth = render_cubemap(renderer, pose, face_size, sensor_height, CUBE_FACES)
    return faces_to_equirect(rgb, height, width), faces_to_equirect(zdepth_to_range(depth), height, width)


def render_equirects(renderer: Renderer, poses: Sequence[Pose], height: int, width: int,
                     sensor_height: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """``render_equirect`` of each pose; a renderer with ``cast_rays`` casts every pose's rays in one call."""
    if not poses or not isinstance(renderer, RayCaster):
        return [render_equirect(renderer, pose, height, width, sensor_height) for pose in poses]
    origins, directions = zip(*(equirect_rays(pose, height, width, sensor_height) for pose in poses))
    rgb, distance = cast_pixel_rays(renderer, np.stack(origins), np.stack(directions),
                                    max(math.pi / height, 2.0 * math.pi / width))
    return list(zip(rgb, distance))


@lru_cache(maxsize=8)
def _range_per_zdepth(face_size: int) -> np.ndarray:
    """(S, S) float32: the length of each face pixel's ray scaled to z = -1, i.e. range / z-depth."""
    return np.linalg.norm(face_camera(face_size).ray_directions(), axis=-1)


def zdepth_to_range(depth: np.ndarray) -> np.ndarray:
    """Face z-depth (..., S, S) metres -> range along each pixel's ray (..., S, S) float32; 0 stays 0."""
    return (depth * _range_per_zdepth(depth.shape[-1])).astype(np.float32)


def range_to_zdepth(distance: np.ndarray) -> np.ndarray:
    """Face range (..., S, S) metres -> z-depth (..., S, S) float32; 0 stays 0."""
    return (distance / _range_per_zdepth(distance.shape[-1])).astype(np.float32)


def equirect_to_faces(equirect: np.ndarray, face_size: int, faces: Sequence[str] = FACE_NAMES,
                      interpolation: str = "auto") -> np.ndarray:
    """Resample an equirect (H, W) or (H, W, C) into faces (N, S, S) or (N, S, S, C), same dtype, in the
    order of ``faces``.

    ``interpolation`` "auto" is bilinear for (H, W, C) images (RGB) and nearest for (H, W) ones: those are
    depth or label maps, where blending would invent surfaces between a foreground and a background (or
    between a hit and 0 = no hit). Depth values are copied as they are: an equirect's range stays range
    (see ``range_to_zdepth``).
    """
    equirect = _check_image(equirect, "equirect")
    faces = _check_faces(faces)
    size = face_camera(face_size).width
    flag = _interpolation_flag(equirect, interpolation)
    map1, map2 = _equirect_to_faces_maps(*equirect.shape[:2], size, faces, flag == cv2.INTER_NEAREST)
    out = cv2.remap(_pad_equirect(equirect), map1, map2, flag, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape((len(faces), size, size) + equirect.shape[2:])


def faces_to_equirect(face_images: np.ndarray, height: int, width: int, faces: Sequence[str] = CUBE_FACES,
                      interpolation: str = "auto") -> np.ndarray:
    """Resample six faces (6, S, S) or (6, S, S, C), named in order by ``faces``, into an equirect (H, W) or
    (H, W, C) of the same dtype. ``interpolation`` as in ``equirect_to_faces``.

    Each equirect pixel samples the one face its ray passes through; within half a pixel of a face's edge the
    edge pixel is repeated rather than blended with the neighbouring face.
    """
    face_images = _check_image(face_images, "face_images", leading=1)
    faces = _check_faces(faces)
    if sorted(faces) != sorted(CUBE_FACES) or face_images.shape[0] != 6:
        raise ValueError(f"faces_to_equirect needs all six faces {CUBE_FACES}, got {faces} for "
                         f"{face_images.shape[0]} images")
    size = face_images.shape[1]
    if face_images.shape[2] != size:
        raise ValueError(f"faces must be square, got {face_images.shape[1]}x{face_images.shape[2]}")
    flag = _interpolation_flag(face_images[0], interpolation)
    map1, map2 = _faces_to_equirect_maps(size, height, width, faces, flag == cv2.INTER_NEAREST)
    atlas = np.ascontiguousarray(face_images).reshape((6 * size, size) + face_images.shape[3:])
    return cv2.remap(atlas, map1, map2, flag, borderMode=cv2.BORDER_REPLICATE)


def _face_rotation(name: str) -> np.ndarray:
    """(3, 3) camera-to-agent rotation of a face (agent at yaw 0)."""
    return agent_view(Pose(np.zeros(3), 0.0), face_camera(1), 0.0, *_FACE_ANGLES[name]).rotation


@lru_cache(maxsize=16)
def _equirect_to_faces_maps(height: int, width: int, face_size: int, faces: tuple[str, ...], nearest: bool):
    """cv2 fixed-point maps from the faces stacked vertically (N*S, S) into the 1-pixel padded equirect."""
    rays = face_camera(face_size).ray_directions()
    dirs = np.concatenate([rays @ _face_rotation(name).T.astype(np.float32) for name in faces])
    lon = np.arctan2(dirs[..., 0], -dirs[..., 2])
    lat = np.arctan2(dirs[..., 1], np.hypot(dirs[..., 0], dirs[..., 2]))
    x = (lon / (2.0 * math.pi) + 0.5) * width - 0.5 + 1.0  # + 1: padding
    y = (0.5 - lat / math.pi) * height - 0.5 + 1.0
    return cv2.convertMaps(x.astype(np.float32), y.astype(np.float32), cv2.CV_16SC2, nninterpolation=nearest)


@lru_cache(maxsize=16)
def _faces_to_equirect_maps(face_size: int, height: int, width: int, faces: tuple[str, ...], nearest: bool):
    """cv2 fixed-point maps from the equirect into the faces stacked vertically (6*S, S)."""
    dirs = equirect_directions(height, width).reshape(-1, 3)
    rotations = [_face_rotation(name).astype(np.float32) for name in faces]  # camera-to-agent
    optical_axes = np.stack([-rotation[:, 2] for rotation in rotations])
    face = np.argmax(dirs @ optical_axes.T, axis=1)  # the face whose optical axis is closest to the ray
    u, v = np.empty(len(dirs), np.float32), np.empty(len(dirs), np.float32)
    for k, rotation in enumerate(rotations):
        mine = face == k
        cam = dirs[mine] @ rotation  # the rays in the face's camera frame
        u[mine], v[mine] = cam[:, 0] / -cam[:, 2], cam[:, 1] / -cam[:, 2]
    half = face_size / 2.0
    x = np.clip(half * u + half - 0.5, 0.0, face_size - 1.0).reshape(height, width)
    y = (np.clip(half - 0.5 - half * v, 0.0, face_size - 1.0) + face * face_size).reshape(height, width)
    return cv2.convertMaps(x.astype(np.float32), y.astype(np.float32), cv2.CV_16SC2, nninterpolation=nearest)


def _pad_equirect(equirect: np.ndarray) -> np.ndarray:
    """A 1-pixel border so remap interpolates across the seams: columns wrap round, and the row beyond each pole
    is the pole row half a turn round (the neighbour over the pole)."""
    width = equirect.shape[1]
    padded = np.empty((equirect.shape[0] + 2, width + 2) + equirect.shape[2:], dtype=equirect.dtype)
    padded[1:-1, 1:-1] = equirect
    padded[0, 1:-1] = np.roll(equirect[0], width // 2, axis=0)
    padded[-1, 1:-1] = np.roll(equirect[-1], width // 2, axis=0)
    padded[:, 0] = padded[:, -2]
    padded[:, -1] = padded[:, 1]
    return padded


def _check_faces(faces: Sequence[str]) -> tuple[str, ...]:
    faces = (faces,) if isinstance(faces, str) else tuple(faces)
    unknown = [name for name in faces if name not in _FACE_ANGLES]
    if unknown or not faces or len(set(faces)) != len(faces):
        raise ValueError(f"faces must be distinct names from {CUBE_FACES}, got {faces}")
    return faces


def _check_image(image: np.ndarray, name: str, leading: int = 0) -> np.ndarray:
    """(lead..., H, W) or (lead..., H, W, C) with C <= 4 channels, a dtype cv2.remap handles."""
    image = np.asarray(image)
    channels = image.shape[2 + leading] if image.ndim == 3 + leading else 1
    if image.ndim not in (2 + leading, 3 + leading) or not 1 <= channels <= 4:
        raise ValueError(f"{name} must have shape {'(N, ' if leading else '('}H, W) or (..., C<=4), "
                         f"got {image.shape}")
    if image.dtype not in (np.uint8, np.uint16, np.int16, np.float32, np.float64):
        raise ValueError(f"{name} dtype {image.dtype} is not one of uint8, uint16, int16, float32, float64")
    return image


def _interpolation_flag(image: np.ndarray, interpolation: str) -> int:
    """The cv2 flag for "linear" / "nearest", or for "auto": nearest for single-channel (H, W) images."""
    if interpolation == "auto":
        interpolation = "nearest" if image.ndim == 2 else "linear"
    if interpolation not in _INTERPOLATIONS:
        raise ValueError(f"interpolation must be 'auto', 'linear' or 'nearest', got {interpolation!r}")
    return _INTERPOLATIONS[interpolation]
