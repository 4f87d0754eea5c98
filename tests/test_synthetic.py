"""The procedural demo house and its R2R-CE episodes."""
import math

import numpy as np
import open3d as o3d
import pytest

from dataforge.actions import FORWARD, LEFT, RIGHT, STOP
from dataforge.geometry import forward_vector, quaternion_to_yaw
from dataforge.scenes import load_scene, resolve_scene_path
from dataforge.synthetic import demo_scene_id, follow_waypoints, make_house, write_demo
from dataforge.synthetic.textures import PATTERNS
from dataforge.trajectories import read_r2r_ce

AGENT_HEIGHT = 1.5
MIN_CLEARANCE = 0.25


@pytest.fixture(scope="module")
def demo_scene(scene_demo):
    scenes_root, _ = scene_demo
    return load_scene(resolve_scene_path(scenes_root, demo_scene_id(0)))


def test_same_seed_gives_identical_files_and_another_seed_another_house(tmp_path):
    first = write_demo(tmp_path / "a", seed=5, num_episodes=4, up_axis="z")
    write_demo(tmp_path / "b", seed=5, num_episodes=4, up_axis="z")
    other = write_demo(tmp_path / "c", seed=6, num_episodes=4, up_axis="z")
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert [str(f) for f in files] == ["episodes/demo/demo.json.gz", "episodes/demo/demo_gt.json.gz",
                                       "scenes/demo/house_5/house_5.glb"]
    assert first == (tmp_path / "a" / "scenes", tmp_path / "a" / "episodes")
    assert all((tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes() for f in files)
    other_glb = other[0] / demo_scene_id(6)
    assert other_glb.read_bytes() != (first[0] / demo_scene_id(5)).read_bytes()


def test_house_is_small_multi_room_and_uses_all_three_colour_sources(demo_scene, scene_demo):
    house = make_house(0)
    assert 4 <= len(house.rooms) <= 6 and len(house.doors) >= len(house.rooms) - 1
    assert 2.6 <= house.wall_height <= 3.0
    assert demo_scene.triangle_count < 30_000
    assert (scene_demo[0] / demo_scene_id(0)).stat().st_size < 2_000_000
    textured = [p for p in demo_scene.parts if p.texture is not None]
    assert len(textured) == 2 * len(house.rooms)   # a wall and a floor texture per room
    assert len({p.texture.tobytes() for p in textured}) == len(textured)
    assert all(p.texture.shape[0] <= 256 and p.texture.shape[1] <= 256 for p in textured)
    assert any(p.vertex_colors is not None for p in demo_scene.parts)
    flat = {p.name for p in demo_scene.parts if p.texture is None and p.vertex_colors is None}
    assert {item.name for item in house.furniture if not item.kind.vertex_coloured} <= flat
    floors = np.concatenate([p.vertices for p in demo_scene.parts if p.name.endswith(" floor")])
    assert np.all(floors[:, 1] == 0.0) and demo_scene.bounds[0, 1] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("pattern", sorted(PATTERNS))
def test_textures_tile_without_a_seam(pattern):
    image = PATTERNS[pattern](np.random.default_rng(0), 128, (180, 140, 90)).astype(np.int32)
    assert image.shape == (128, 128, 3)
    for axis in (0, 1):
        steps = np.abs(np.diff(image, axis=axis)).mean(axis=(1 - axis, 2))   # between neighbouring lines
        wrap = np.abs(image.take(0, axis) - image.take(-1, axis)).mean()    # where the texture repeats
        assert wrap <= steps.max()


def test_episode_files_follow_the_r2r_ce_layout(scene_demo_episodes):
    episodes, ground_truth = scene_demo_episodes
    assert set(episodes) == {"episodes", "instruction_vocab"} and len(episodes["episodes"]) == 12
    assert episodes["instruction_vocab"]["word_list"][:2] == ["<pad>", "<unk>"]
    for episode in episodes["episodes"]:
        assert list(episode) == ["episode_id", "trajectory_id", "scene_id", "start_position", "start_rotation",
                                 "info", "goals", "instruction", "reference_path"]
        assert isinstance(episode["episode_id"], int) and episode["scene_id"] == demo_scene_id(0)
        assert set(episode["instruction"]) == {"instruction_text", "instruction_tokens"}
        assert episode["goals"][0]["radius"] == 3.0
        assert episode["goals"][0]["position"] == episode["reference_path"][-1]
        assert episode["start_position"] == episode["reference_path"][0]
        assert all(point[1] == 0.0 for point in episode["reference_path"])   # agent base on the floor
        quaternion_to_yaw(episode["start_rotation"])   # a unit pure-yaw [x, y, z, w]; raises otherwise
        straight = math.dist(episode["start_position"], episode["goals"][0]["position"])
        assert straight <= episode["info"]["geodesic_distance"] < 3 * straight + 5
        gt = ground_truth[str(episode["episode_id"])]
        assert list(gt) == ["locations", "actions", "forward_steps"]
    assert set(ground_truth) == {str(e["episode_id"]) for e in episodes["episodes"]}


def test_gt_actions_replayed_by_dead_reckoning_give_the_gt_locations(scene_demo_episodes):
    episodes, ground_truth = scene_demo_episodes
    for episode in episodes["episodes"]:
        gt = ground_truth[str(episode["episode_id"])]
        position = np.array(episode["start_position"])
        yaw = quaternion_to_yaw(episode["start_rotation"])
        replayed = [position]
        for action in gt["actions"]:
            if action == FORWARD:
                position = position + 0.25 * forward_vector(yaw)
                replayed.append(position)
            elif action in (LEFT, RIGHT):
                yaw += math.radians(15.0) * (1 if action == LEFT else -1)
        np.testing.assert_allclose(replayed, gt["locations"], atol=1e-6)
        assert gt["actions"][-1] == STOP and STOP not in gt["actions"][:-1]
        assert gt["forward_steps"] == gt["actions"].count(FORWARD)


def test_episodes_end_within_the_goal_radius(scene_demo_episodes):
    episodes, ground_truth = scene_demo_episodes
    for episode in episodes["episodes"]:
        end = ground_truth[str(episode["episode_id"])]["locations"][-1]
        goal = episode["goals"][0]
        assert math.dist(end, goal["position"]) <= goal["radius"]
        assert math.dist(end, goal["position"]) <= 0.25   # the follower stops within one step


def test_every_recorded_position_keeps_clear_of_walls_and_furniture(demo_scene, scene_demo_episodes):
    episodes, ground_truth = scene_demo_episodes
    raycaster = o3d.t.geometry.RaycastingScene()
    for part in demo_scene.parts:
        above_floor = part.faces[~np.all(np.abs(part.vertices[part.faces][..., 1]) < 1e-6, axis=1)]
        if len(above_floor):
            raycaster.add_triangles(o3d.core.Tensor(np.ascontiguousarray(part.vertices)),
                                    o3d.core.Tensor(above_floor.astype(np.uint32)))
    locations = np.concatenate([gt["locations"] for gt in ground_truth.values()])
    heights = np.linspace(0.0, AGENT_HEIGHT, 31)   # the agent's body, every 5 cm
    body = (locations[:, None, :] + heights[None, :, None] * [0.0, 1.0, 0.0]).reshape(-1, 3)
    distance = raycaster.compute_distance(o3d.core.Tensor(body.astype(np.float32))).numpy()
    assert distance.min() >= MIN_CLEARANCE
    # and the positions are inside the house, i.e. something is above them (the ceiling)
    up = np.concatenate([locations, np.tile([0.0, 1.0, 0.0], (len(locations), 1))], axis=1)
    assert np.all(np.isfinite(raycaster.cast_rays(o3d.core.Tensor(up.astype(np.float32)))["t_hit"].numpy()))
    assert len(episodes["episodes"]) == len(ground_truth)


def test_instruction_names_the_goal_landmark_and_it_stands_next_to_the_goal(demo_scene, scene_demo_episodes):
    episodes, _ = scene_demo_episodes
    house = make_house(0)
    landmarks = {item.name: item for item in house.furniture if not item.kind.vertex_coloured}
    parts = {part.name: part for part in demo_scene.parts}
    for episode in episodes["episodes"]:
        text = episode["instruction"]["instruction_text"]
        named = [name for name in landmarks if f"the {name} in the " in text]
        assert len(named) == 1, text
        landmark = landmarks[named[0]]
        assert f"the {named[0]} in the {house.rooms[landmark.room].name}." in text
        assert any(f"the {room.name} through the door" in text for room in house.rooms)
        mesh = parts[named[0]].vertices[:, [0, 2]]   # the landmark's own geometry in the glb
        goal = np.array(episode["goals"][0]["position"])[[0, 2]]
        gap = np.maximum(np.maximum(mesh.min(axis=0) - goal, goal - mesh.max(axis=0)), 0.0)
        assert np.linalg.norm(gap) <= 0.61


def test_first_door_is_described_on_the_side_where_it_is(scene_demo_episodes):
    episodes, _ = scene_demo_episodes
    doors = [door.centre for door in make_house(0).doors]
    sides = set()
    for episode in episodes["episodes"]:
        start = np.array(episode["start_position"])
        approach = np.array(episode["reference_path"][1])[[0, 2]]   # the waypoint before the first doorway
        door = min(doors, key=lambda centre: np.linalg.norm(centre - approach))
        to_door = np.array([door[0], 0.0, door[1]]) - start
        yaw = quaternion_to_yaw(episode["start_rotation"])
        ahead, left = to_door @ forward_vector(yaw), to_door @ forward_vector(yaw + math.pi / 2)
        text = episode["instruction"]["instruction_text"]
        for phrase, holds in (("on your left", left > abs(ahead)), ("on your right", -left > abs(ahead)),
                              ("in front of you", ahead > abs(left)), ("behind you", -ahead > abs(left))):
            if f"through the door {phrase}" in text:
                assert holds, (text, ahead, left)
                sides.add(phrase)
    assert len(sides) >= 3   # the episodes use most of the phrases


def test_demo_episodes_read_back_with_the_r2r_ce_reader(scene_demo):
    _, episodes_dir = scene_demo
    episodes = list(read_r2r_ce(episodes_dir, "demo"))
    assert len(episodes) == 12 and all(e.actions and e.locations is not None for e in episodes)
    assert {e.scene_id for e in episodes} == {demo_scene_id(0)}


def test_follower_turns_left_toward_a_waypoint_on_the_left_and_stops_within_a_step():
    # facing -Z (yaw 0), a waypoint 1 m along -X is 90 degrees to the left: six 15-degree LEFT turns
    actions, locations = follow_waypoints([0.0, 0.0, 0.0], 0.0, [[-1.0, 0.0, 0.0]])
    assert actions == [LEFT] * 6 + [FORWARD] * 3 + [STOP]
    np.testing.assert_allclose(locations[:, 0], [0.0, -0.25, -0.5, -0.75], atol=1e-12)
    np.testing.assert_allclose(locations[:, [1, 2]], 0.0, atol=1e-12)
