"""The walkable grid of every floor level: geodesic distances and paths in box scenes, on stairs, with a step
too high, in the demo house; the expert over it."""
import math

import numpy as np
import pytest

from dataforge.recipe import AgentConfig, RecoveryConfig
from dataforge.recovery import Collider, Oracle, recovery_rollouts
from dataforge.recovery.navigation import NavGrid
from dataforge.scenes import load_scene, resolve_scene_path
from dataforge.trajectories import read_episodes
from tests.scene_helpers import box_scene

WALL = ((1.0, 0.0, -3.0), (1.2, 2.5, 3.0))


def floors_episodes(scene_floors, kind):
    _, episodes_dir, _, scene, layout = scene_floors[kind]
    return scene, layout, list(read_episodes("r2r_ce", episodes_dir, split="floors"))


def test_the_geodesic_around_a_wall_is_the_taut_string_around_its_end():
    grid = NavGrid.for_scene(box_scene(WALL), AgentConfig(radius_m=0.1))
    start, goal = np.array([0.0, 0.0, 0.0]), np.array([2.5, 0.0, 0.0])
    # around the end of the wall, a radius off its corners (1, 3) and (1.2, 3)
    around = math.hypot(1.0, 3.1) + 0.2 + math.hypot(1.3, 3.1)
    # the route is pulled taut over grid cells, not round the corners themselves: within 1.5 %
    assert around <= grid.geodesic_distance(start, goal) <= 1.015 * around
    path = grid.path(start, goal)
    assert np.abs(path[:, 2]).max() == pytest.approx(3.1, abs=0.06)   # round either end
    np.testing.assert_allclose(path[[0, -1]], [start, goal], atol=0.03)


def test_an_open_floor_gives_the_straight_line_and_a_point_snaps_to_the_floor_below_it():
    grid = NavGrid.for_scene(box_scene(), AgentConfig())
    assert grid.geodesic_distance([-3.0, 0.0, -2.0], [3.0, 0.0, 2.0]) == pytest.approx(math.hypot(6, 4), rel=1e-3)
    np.testing.assert_allclose(grid.snap([[0.51, 1.25, 0.0]]), [[0.5, 0.0, 0.0]], atol=1e-6)
    assert grid.floor_heights([[0.5, 1.25, 0.0], [0.5, -0.5, 0.0]]) == pytest.approx([0.0, np.nan], nan_ok=True)


def test_a_wall_that_closes_the_room_makes_the_far_side_unreachable():
    closed = ((1.0, 0.0, -5.0), (1.2, 2.5, 5.0))
    grid = NavGrid.for_scene(box_scene(closed), AgentConfig())
    assert grid.geodesic_distance([0.0, 0.0, 0.0], [2.5, 0.0, 0.0]) == math.inf
    assert len(grid.path([0.0, 0.0, 0.0], [2.5, 0.0, 0.0])) == 0
    assert grid.connected([[0.0, 0.0, 0.0]], [[-2.0, 0.0, 3.0]]).all()


def test_up_the_straight_flight_the_geodesic_is_the_ramp_over_the_treads(scene_floors):
    scene, layout, (up, down) = floors_episodes(scene_floors, "straight")
    grid = NavGrid.for_scene(scene, AgentConfig())
    assert up.goal[1] == pytest.approx(layout.storey_m)   # the goal is upstairs
    # flat to the first riser (x 1.5), the flight as a ramp to the upper floor's edge (x 5.7), then flat on
    flight_end = 1.5 + 15 * layout.tread_m
    top = np.array([flight_end, layout.storey_m, 0.95])
    expected = (1.0 + math.hypot(flight_end - 1.5, layout.storey_m)
                + np.linalg.norm((up.goal - top)[[0, 2]]))
    assert grid.geodesic_distance(up.start.position, up.goal) == pytest.approx(expected, rel=0.03)
    assert grid.geodesic_distance(down.start.position, down.goal) == pytest.approx(expected, rel=0.03)
    path = grid.path(up.start.position, up.goal)
    assert path[-1, 1] == pytest.approx(layout.storey_m, abs=1e-4)
    # every cell over the flight (below the roof) stands on a tread
    cells = grid.cells
    on_the_stairs = cells[(cells[:, 0] > 1.5) & (cells[:, 0] < flight_end) & (cells[:, 2] < 1)
                          & (cells[:, 1] < 2 * layout.storey_m)]
    assert np.allclose(on_the_stairs[:, 1] / layout.riser_m, np.round(on_the_stairs[:, 1] / layout.riser_m),
                       atol=1e-3)


def test_the_u_turn_goes_up_one_flight_over_the_landing_and_back_up_the_other(scene_floors):
    scene, layout, (up, _) = floors_episodes(scene_floors, "landing")
    grid = NavGrid.for_scene(scene, AgentConfig())
    path = grid.path(up.start.position, up.goal)
    assert path[-1, 1] == pytest.approx(layout.storey_m, abs=1e-4)
    # it climbs all the way (never down more than a step), over the landing (x > 3.2 at its height)
    assert np.all(np.diff(path[:, 1]) >= -1e-4)
    landing = 8 * layout.riser_m
    assert any(abs(p[1] - landing) < 1e-4 and p[0] >= 1.5 + 7 * layout.tread_m - 1e-6 for p in path)
    # straight lines up a flight and back: longer than the straight 3-D line, shorter than the tread path
    length = grid.geodesic_distance(up.start.position, up.goal)
    assert np.linalg.norm(up.goal - up.start.position) < length < up.extra["geodesic_distance"]


def test_a_step_higher_than_max_climb_joins_nothing_and_a_body_that_climbs_it_gets_through(scene_floors):
    scene, layout, (onto, off) = floors_episodes(scene_floors, "high_step")
    low = NavGrid.for_scene(scene, AgentConfig(max_climb_m=0.2))
    assert low.geodesic_distance(onto.start.position, onto.goal) == math.inf
    assert low.geodesic_distance(off.start.position, off.goal) == math.inf
    high = NavGrid.for_scene(scene, AgentConfig(max_climb_m=0.4))
    straight = np.linalg.norm((onto.goal - onto.start.position)[[0, 2]])
    assert high.geodesic_distance(onto.start.position, onto.goal) == pytest.approx(straight, rel=0.02)


def test_the_grid_is_built_once_per_scene_and_body(scene_floors):
    scene = scene_floors["straight"][3]
    assert NavGrid.for_scene(scene, AgentConfig()) is NavGrid.for_scene(scene, AgentConfig())
    assert NavGrid.for_scene(scene, AgentConfig(radius_m=0.2)) is not NavGrid.for_scene(scene, AgentConfig())


# ---------------------------------------------------------------------------------------------- demo house

def test_demo_geodesics_lie_between_the_straight_line_and_the_reference_path(scene_demo):
    """The synthetic episodes' info.geodesic_distance is their reference path's length (through the room
    centres and doorways), which no shortest path exceeds; habitat's would be the navmesh's."""
    scenes_root, episodes_dir = scene_demo
    episodes = list(read_episodes("r2r_ce", episodes_dir, split="demo"))
    grid = NavGrid.for_scene(load_scene(resolve_scene_path(scenes_root, episodes[0].scene_id)), AgentConfig())
    for episode in episodes:
        geodesic = grid.geodesic_distance(episode.start.position, episode.goal)
        straight = np.linalg.norm(episode.goal - episode.start.position)
        assert straight - 0.05 <= geodesic <= episode.extra["geodesic_distance"] + 0.05, episode.episode_id


# ---------------------------------------------------------------------------------------------- the expert

@pytest.mark.parametrize("kind", ["straight", "landing"])
def test_the_expert_climbs_the_stairs_to_an_upper_floor_goal_and_comes_back_down(scene_floors, kind):
    scene, layout, episodes = floors_episodes(scene_floors, kind)
    for episode in episodes:
        oracle = Oracle(episode, Collider(scene, AgentConfig()), stop_radius_m=0.5)
        assert oracle.unreachable(episode.start.position) is None
        pose, progress, actions = episode.start, 0, 0
        while actions < 300:
            action, progress = oracle.act(pose, progress)
            actions += 1
            if action == 0:
                break
            pose = oracle.step(pose, action)
        assert np.linalg.norm(pose.position - episode.goal) <= 0.5, (episode.episode_id, pose.position)


def test_a_step_too_high_is_no_route_up_front_naming_where(scene_floors):
    scene, layout, (onto, _) = floors_episodes(scene_floors, "high_step")
    rollouts, stats = recovery_rollouts(onto, scene, RecoveryConfig(rollouts=3, beta=0.0))
    assert rollouts == [] and stats.dropped == {"no_route": 3} and stats.steps == 0
    (where,) = stats.no_route_at
    assert where.startswith(f"episode {onto.episode_id}: no walkable route from (3.")
    assert "to (4." in where and "climbing at most 0.2 m" in where
