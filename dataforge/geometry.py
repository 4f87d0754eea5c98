"""Poses, cameras and views in the Habitat frame.

Conventions (Habitat / VLN-CE): Y is up, the agent looks along -Z at yaw 0, a left turn is +yaw (rotation
about +Y), quaternions are [x, y, z, w]. Cameras follow the same OpenGL convention: +X right, +Y up, looking
along -Z. Positions are metres, angles radians unless a name says ``_deg``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

UP = np.array([0.0, 1.0, 0.0])


def wrap_angle(angle: float) -> float:
    """Angle in radians wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def yaw_to_quaternion(yaw: float) -> np.ndarray:
    """(4,) float64 quaternion [x, y, z, w] of a rotation by ``yaw`` radians about +Y."""
    return np.array([0.0, math.sin(yaw / 2.0), 0.0, math.cos(yaw / 2.0)])


def quaternion_to_yaw(q, tol: float = 1e-3) -> float:
    """Yaw in radians, wrapped to [-pi, pi), of a quaternion [x, y, z, w] that rotates about +Y only.

    Raises ValueError when ``q`` is not 4 finite numbers, not unit length, or tilts the agent (x or z
    component beyond ``tol``): an agent in VLN-CE only ever rotates about the vertical axis.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"expected 4 finite numbers [x, y, z, w], got {np.asarray(q).tolist()}")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > tol:
        raise ValueError(f"quaternion is not unit length (norm {norm:.4f})")
    x, y, z, w = q / norm
    if abs(x) > tol or abs(z) > tol:
        raise ValueError(f"quaternion is not a pure yaw about +Y (x={x:.4f}, z={z:.4f})")
    return wrap_angle(2.0 * math.atan2(y, w))


def forward_vector(yaw: float) -> np.ndarray:
    """(3,) unit vector the agent faces at ``yaw``: -Z rotated about +Y, i.e. (-sin yaw, 0, -cos yaw)."""
    return np.array([-math.sin(yaw), 0.0, -math.cos(yaw)])


def yaw_of_direction(direction) -> float:
    """Yaw in radians that faces the horizontal part of ``direction`` (3,)."""
    return wrap_angle(math.atan2(-float(direction[0]), -float(direction[2])))


_ROWS_PER_PRODUCT = 4096


def rotate_rows(vectors: np.ndarray, rotation: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(..., N, 3) row vectors rotated by (..., 3, 3) ``rotation`` (``v @ rotation.T``), in the dtype of
    ``vectors``. Computed in slices of rows: one large product would start OpenBLAS threads that spin against
    the other worker processes of a build."""
    vectors = np.asarray(vectors)
    transposed = np.swapaxes(np.asarray(rotation), -1, -2).astype(vectors.dtype)
    if out is None:
        out = np.empty(np.broadcast_shapes(vectors.shape, transposed.shape[:-2] + (1, 3)), vectors.dtype)
    for i in range(0, vectors.shape[-2], _ROWS_PER_PRODUCT):
        np.matmul(vectors[..., i:i + _ROWS_PER_PRODUCT, :], transposed, out=out[..., i:i + _ROWS_PER_PRODUCT, :])
    return out


def rotation_y(angle: float) -> np.ndarray:
    """(3, 3) rotation matrix about +Y by ``angle`` radians (counter-clockwise seen from above = left)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_x(angle: float) -> np.ndarray:
    """(3, 3) rotation matrix about +X by ``angle`` radians (positive pitches a -Z camera up)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass(frozen=True)
class Pose:
    """Agent pose: ``position`` (3,) metres of the agent's base on the floor, ``yaw`` radians about +Y, and
    ``pitch`` radians (positive up) that LOOK_UP / LOOK_DOWN have tilted the agent's sensors by.

    The body never tilts (``quaternion`` is the yaw alone); as in Habitat, the pitch turns the sensor about its
    own x axis, after the yaw. Views that follow it (the monocular camera: ``sensor_view``) add it to their
    pitch; the panorama stays level.
    """

    position: np.ndarray
    yaw: float
    pitch: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "position", np.asarray(self.position, dtype=np.float64).reshape(3))
        object.__setattr__(self, "yaw", wrap_angle(float(self.yaw)))
        object.__setattr__(self, "pitch", wrap_angle(float(self.pitch)))

    @property
    def quaternion(self) -> np.ndarray:
        """(4,) [x, y, z, w] of the body (the yaw; the pitch is the sensors')."""
        return yaw_to_quaternion(self.yaw)

    @property
    def heading(self) -> np.ndarray:
        """(3,) unit forward vector."""
        return forward_vector(self.yaw)

    def __eq__(self, other):
        return (isinstance(other, Pose) and np.array_equal(self.position, other.position)
                and self.yaw == other.yaw and self.pitch == other.pitch)

    def __hash__(self):
        return hash((tuple(self.position.tolist()), self.yaw, self.pitch))


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics: ``width`` x ``height`` pixels, horizontal field of view ``hfov_deg``, square pixels."""

    width: int
    height: int
    hfov_deg: float

    @property
    def focal(self) -> float:
        """Focal length in pixels."""
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.focal))

    def intrinsics(self) -> np.ndarray:
        """(3, 3) K matrix for pixel coordinates with the origin at the top-left corner of the image."""
        f = self.focal
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])

    def ray_directions(self) -> np.ndarray:
        """(H, W, 3) float32 ray directions in the camera frame through pixel centres, scaled so z = -1.

        With this scaling a ray's hit parameter t is the z-depth of the hit (distance along the optical axis).
        """
        f = self.focal
        u = (np.arange(self.width) + 0.5 - self.width / 2.0) / f
        v = -(np.arange(self.height) + 0.5 - self.height / 2.0) / f
        dirs = np.empty((self.height, self.width, 3), dtype=np.float32)
        dirs[..., 0] = u[None, :]
        dirs[..., 1] = v[:, None]
        dirs[..., 2] = -1.0
        return dirs

    def gl_projection(self, near: float, far: float) -> np.ndarray:
        """(4, 4) row-major OpenGL projection of the camera frame, clipping at ``near`` and ``far`` metres.

        OpenGL samples pixel (row, col) at its centre, window coordinates (col + 0.5, H - row - 0.5) with
        y up, so through this projection it shows exactly the ray ``ray_directions()[row, col]``.
        """
        f = self.focal
        return np.array([
            [2.0 * f / self.width, 0.0, 0.0, 0.0],
            [0.0, 2.0 * f / self.height, 0.0, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ])


@dataclass(frozen=True)
class View:
    """A camera placed in the world: ``origin`` (3,) metres and ``rotation`` (3, 3) camera-to-world.

    The columns of ``rotation`` are the camera's right, up and backward axes in world coordinates.
    """

    origin: np.ndarray
    rotation: np.ndarray
    camera: Camera = field(compare=False)

    def __post_init__(self):
        object.__setattr__(self, "origin", np.asarray(self.origin, dtype=np.float64).reshape(3))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=np.float64).reshape(3, 3))

    def world_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Origins (H, W, 3) and directions (H, W, 3) float32 in the world frame; t along them is z-depth."""
        dirs = rotate_rows(self.camera.ray_directions().reshape(-1, 3), self.rotation).reshape(
            self.camera.height, self.camera.width, 3)
        origins = np.broadcast_to(self.origin.astype(np.float32), dirs.shape)
        return origins, dirs

    def world_to_camera(self) -> np.ndarray:
        """(4, 4) row-major float64 transform of world points (metres) into the camera frame."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation.T
        matrix[:3, 3] = -self.rotation.T @ self.origin
        return matrix


def agent_view(pose: Pose, camera: Camera, sensor_height: float, yaw_offset: float = 0.0,
               pitch: float = 0.0) -> View:
    """The view of a camera mounted ``sensor_height`` metres above the agent's base, turned ``yaw_offset``
    radians left of the heading and pitched ``pitch`` radians up from level (``pose.pitch`` is not added:
    panorama faces stay level)."""
    rotation = rotation_y(pose.yaw + yaw_offset) @ rotation_x(pitch)
    return View(pose.position + UP * sensor_height, rotation, camera)


def sensor_view(pose: Pose, camera: Camera, sensor_height: float, mount_pitch: float = 0.0) -> View:
    """The agent's own camera: looking along the heading, pitched by the agent's looks (``pose.pitch``) plus
    ``mount_pitch`` radians up at which the camera is mounted."""
    return agent_view(pose, camera, sensor_height, 0.0, pose.pitch + mount_pitch)
