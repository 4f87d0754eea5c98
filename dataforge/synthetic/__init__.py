"""A procedural demo house and R2R-CE episodes in it, deterministic from a seed, for trying dataforge
without Matterport data:

    scenes_root, episodes_dir = write_demo("demo", seed=0, num_episodes=10)
    # demo/scenes/demo/house_0/house_0.glb, demo/episodes/demo/demo.json.gz and demo_gt.json.gz

The house has 4-6 rooms with textured walls and floors, doorways, furniture landmarks with flat colours and
vertex-coloured plants and lamps; routes go room to room through the doorways and stop next to a landmark.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..scenes import UP_AXES
from .episodes import episode_records, write_gzip_json
from .layout import House, make_house
from .meshes import house_scene, write_house_glb
from .routes import Route, follow_waypoints, sample_routes

__all__ = ["House", "Route", "demo_scene_id", "follow_waypoints", "house_scene", "make_house",
           "sample_routes", "write_demo", "write_episodes", "write_house"]


def demo_scene_id(seed: int) -> str:
    """The scene_id episodes use for the house of ``seed``, relative to the scenes root (mp3d-style)."""
    return f"demo/house_{seed}/house_{seed}.glb"


def write_house(path, seed: int = 0, up_axis: str = "y") -> Path:
    """Write the house of ``seed`` to ``path`` (glb), Y-up as Habitat or Z-up (``"z"``) as Matterport."""
    return _write_house(make_house(seed), path, up_axis)


def write_episodes(directory, seed: int = 0, num_episodes: int = 10, split: str = "demo",
                   scene_id: str | None = None) -> tuple[Path, Path]:
    """Write ``num_episodes`` episodes in the house of ``seed`` to ``directory/{split}/{split}.json.gz`` and
    ``{split}_gt.json.gz``; returns both paths. ``scene_id`` defaults to ``demo_scene_id(seed)``."""
    return _write_episodes(make_house(seed), directory, num_episodes, split, scene_id or demo_scene_id(seed))


def write_demo(root, seed: int = 0, num_episodes: int = 10, up_axis: str = "y",
               splits: tuple[str, ...] = ("demo",)) -> tuple[Path, Path]:
    """The whole demo bundle under ``root``: the house in ``root/scenes/`` and the episodes in
    ``root/episodes/``, the same ones under each split name of ``splits``. Returns (scenes root, episodes
    directory); the same arguments give the same bytes."""
    root = Path(root)
    scenes_root, episodes_dir = root / "scenes", root / "episodes"
    house = make_house(seed)
    _write_house(house, scenes_root / demo_scene_id(seed), up_axis)
    for split in splits:
        _write_episodes(house, episodes_dir, num_episodes, split, demo_scene_id(seed))
    return scenes_root, episodes_dir


def _write_house(house: House, path, up_axis: str) -> Path:
    if up_axis not in UP_AXES:
        raise InputError("", "up_axis", f"expected one of {', '.join(UP_AXES)}, got {up_axis!r}")
    return write_house_glb(house, path, up_axis)


def _write_episodes(house: House, directory, num_episodes: int, split: str, scene_id: str) -> tuple[Path, Path]:
    episodes, ground_truth = episode_records(house, sample_routes(house, num_episodes), scene_id)
    split_dir = Path(directory) / split
    return (write_gzip_json(split_dir / f"{split}.json.gz", episodes),
            write_gzip_json(split_dir / f"{split}_gt.json.gz", ground_truth))
