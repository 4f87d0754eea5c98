"""Camera pitch: the monocular view pitched by the agent's looks and by its mount, checked ray by ray."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dataforge.geometry import Camera, Pose, agent_view, sensor_view

CAMERA = Camera(16, 12, 79.0)  # RxR-CE's HFOV, a small 4:3 image


def rotated_about(vectors, axis, angle):
    """(..., 3) vectors rotated by ``angle`` radians about the unit ``axis`` (right hand), by scipy."""
    rotation = Rotation.from_rotvec(np.asarray(axis, dtype=np.float64) * angle)
    return rotation.apply(vectors.reshape(-1, 3)).reshape(vectors.shape)


@pytest.mark.parametrize("yaw, pitch", [(0.0, math.radians(30)), (2.0, math.radians(-30)), (-1.1, math.radians(60))])
def test_a_pitched_view_is_the_level_view_rotated_about_the_cameras_x_axis(yaw, pitch):
    pose = Pose([0.4, 0.1, -2.0], yaw)
    level = agent_view(pose, CAMERA, 0.88)
    tilted = sensor_view(Pose(pose.position, yaw, pitch), CAMERA, 0.88)
    level_origins, level_rays = level.world_rays()
    origins, rays = tilted.world_rays()
    right = level.rotation[:, 0]  # the camera's x axis in the world: horizontal, to the right of the heading
    assert right[1] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(rays, rotated_about(level_rays, right, pitch), atol=1e-6)
    np.testing.assert_array_equal(origins, level_origins)  # the camera turns in place
    # a positive pitch looks up: the optical axis (-Z of the camera) rises by the pitch
    assert math.asin(-tilted.rotation[1, 2]) == pytest.approx(pitch, abs=1e-12)


def test_the_mount_pitch_adds_to_the_looks():
    pose = Pose([0.0, 0.0, 0.0], 0.7, math.radians(30))
    mounted = sensor_view(pose, CAMERA, 1.25, mount_pitch=math.radians(-45))
    np.testing.assert_allclose(mounted.rotation, agent_view(pose, CAMERA, 1.25, 0.0, math.radians(-15)).rotation,
                               atol=1e-12)
    level_body = agent_view(pose, CAMERA, 1.25)  # agent_view alone (the panorama faces) ignores the looks
    np.testing.assert_allclose(level_body.rotation, agent_view(Pose(pose.position, 0.7), CAMERA, 1.25).rotation)


def test_pitch_is_part_of_the_pose():
    assert Pose([0, 0, 0], 0.5, 0.1) != Pose([0, 0, 0], 0.5)
    assert Pose([0, 0, 0], 0.5, 2 * math.pi + 0.1).pitch == pytest.approx(0.1)
    np.testing.assert_allclose(Pose([0, 0, 0], 0.5, 0.3).quaternion, Pose([0, 0, 0], 0.5).quaternion)
