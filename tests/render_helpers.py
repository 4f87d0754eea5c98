"""Helpers of the renderer tests: scenes and the views that compare one backend with another."""
import tempfile

from dataforge.geometry import Pose
from dataforge.panorama import cubemap_views
from dataforge.scenes import load_scene
from dataforge.synthetic import make_house, write_house

SENSOR_HEIGHT = 1.25


def demo_house():
    """The demo house (seed 0) and the 128 px cube faces of a pose in each room, turned 0.7 rad per room."""
    with tempfile.TemporaryDirectory() as tmp:
        scene = load_scene(write_house(f"{tmp}/house.glb", seed=0))
    poses = [Pose([room.centre[0], 0.0, room.centre[1]], 0.7 * k) for k, room in enumerate(make_house(0).rooms)]
    return scene, [view for pose in poses for view in cubemap_views(pose, 128, SENSOR_HEIGHT)]
