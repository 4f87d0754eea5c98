"""Trajectories that change level, through the real build, on the generated multi-level scenes
(``dataforge.synthetic.floors``): actions alone walk over the treads, the follower stands on them, a camera
inside geometry is refused (or skipped and counted), and recovery on a step too high says where it fails."""
import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from dataforge.geometry import Pose
from dataforge.recipe import AgentConfig
from dataforge.recovery import Collider
from dataforge.trajectories import follow_reference_path, read_episodes
from dataforge.trajectories.replay import dead_reckon
from tests.build_helpers import demo_cache, run_cli, small_recipe  # noqa: F401 - autouse fixture
from tests.scene_helpers import box_scene

SENSOR_HEIGHT_M = 1.25


def floors_recipe(folder, scene_floors, kind, fmt="jsonl", overrides=None, jsonl=None):
    """A small recipe reading the ``kind`` scene's episodes (JSON Lines actions alone, or R2R-CE with ground
    truth), writing table frames (every pose)."""
    scenes_root, episodes_dir, actions_only, _, _ = scene_floors[kind]
    inputs = {"format": fmt, "path": str(jsonl or (actions_only if fmt == "jsonl" else episodes_dir)),
              "scenes_root": str(scenes_root), "up_axis": "y", **({"split": "floors"} if fmt == "r2r_ce" else {})}
    return small_recipe(folder, {"inputs": inputs, "output.frames_table": True, "panorama.enabled": False,
                                 "tasks": ["action"], "camera.width": 32, "camera.height": 32,
                                 **(overrides or {})})


def frame_positions(out_dir) -> dict[str, np.ndarray]:
    table = pq.read_table(out_dir / "data" / "frames", columns=["episode_id", "frame_index", "position"]).to_pylist()
    by_episode: dict = {}
    for row in sorted(table, key=lambda r: (r["episode_id"], r["frame_index"])):
        by_episode.setdefault(row["episode_id"], []).append(row["position"])
    return {k: np.array(v) for k, v in by_episode.items()}


def on_a_surface(layout, positions) -> np.ndarray:
    """(N,) metres from each position's feet to the nearest box top under it."""
    return np.abs(layout.floor_heights(positions, positions[:, 1]) - positions[:, 1])


@pytest.mark.parametrize("kind", ["straight", "landing"])
def test_actions_alone_walk_up_and_down_the_stairs_with_the_feet_on_the_treads(tmp_path, capsys, scene_floors, kind):
    recipe = floors_recipe(tmp_path, scene_floors, kind)
    code, err, _ = run_cli(capsys, "build", recipe)
    assert code == 0, err
    layout = scene_floors[kind][4]
    up, down = (frame_positions(tmp_path / "out")[f"{kind}-{i}"] for i in (1, 2))
    for walked in (up, down):
        assert on_a_surface(layout, walked).max() < 1e-3
        assert np.all(np.abs(np.diff(walked[:, 1])) <= 0.2 + 1e-6)   # never more than max_climb_m at once
    assert up[0, 1] == pytest.approx(0.0, abs=1e-4) and up[-1, 1] == pytest.approx(layout.storey_m, abs=1e-4)
    assert down[0, 1] == pytest.approx(layout.storey_m, abs=1e-4) and down[-1, 1] == pytest.approx(0.0, abs=1e-4)


def test_actions_alone_from_a_start_in_mid_air_are_refused_naming_the_start(tmp_path, capsys, scene_floors):
    line = json.loads(scene_floors["straight"][2].read_text().splitlines()[0])
    line["start_position"][1] += 1.0
    floating = tmp_path / "floating.jsonl"
    floating.write_text(json.dumps(line) + "\n")
    code, err, _ = run_cli(capsys, "build", floors_recipe(tmp_path, scene_floors, "straight", jsonl=floating))
    assert code == 2 and len(err) == 1
    assert "episode straight-1.start_position: no floor within 0.2 m under the start (0.50, 1.00, 0.50)" in err[0]


def test_ground_truth_locations_build_as_they_are(tmp_path, capsys, scene_floors):
    recipe = floors_recipe(tmp_path, scene_floors, "landing", fmt="r2r_ce")
    code, err, _ = run_cli(capsys, "build", recipe)
    assert code == 0, err
    layout = scene_floors["landing"][4]
    for walked in frame_positions(tmp_path / "out").values():
        assert on_a_surface(layout, walked).max() < 1e-3


def dead_reckoned_lines(scene_floors, kind, folder):
    """The kind's JSON Lines episodes with the poses of dead reckoning at the start height (the flat walk an
    actions-alone replay used to make)."""
    lines = [json.loads(line) for line in scene_floors[kind][2].read_text().splitlines()]
    for line in lines:
        start = Pose(np.array(line["start_position"]), 2 * math.atan2(line["start_rotation"][1],
                                                                       line["start_rotation"][3]))
        line["poses"] = [{"position": p.position.tolist(), "rotation": p.quaternion.tolist()}
                         for p in dead_reckon(start, line["actions"])]
    path = folder / "flat.jsonl"
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return path


def test_a_camera_inside_the_steps_is_refused_naming_the_episode_and_the_step(tmp_path, capsys, scene_floors):
    recipe = floors_recipe(tmp_path, scene_floors, "straight",
                           jsonl=dead_reckoned_lines(scene_floors, "straight", tmp_path))
    code, err, _ = run_cli(capsys, "build", recipe)
    assert code == 2 and len(err) == 1
    assert "episode straight-1: step " in err[0] and "is inside the scene's geometry" in err[0]
    assert not (tmp_path / "out" / "meta").exists()


def test_with_the_check_off_such_poses_are_rendered_as_they_are(tmp_path, capsys, scene_floors):
    flat = dead_reckoned_lines(scene_floors, "straight", tmp_path)
    recipe = floors_recipe(tmp_path, scene_floors, "straight", jsonl=flat,
                           overrides={"camera.refuse_inside_geometry": False})
    code, err, _ = run_cli(capsys, "build", recipe)
    assert code == 0, err
    info = json.loads((tmp_path / "out" / "meta" / "info.json").read_text())
    assert info["counts"]["episodes"] == 2 and "skipped_episodes" not in info


def test_with_on_error_skip_such_episodes_are_left_out_and_counted(tmp_path, capsys, scene_floors):
    flat = dead_reckoned_lines(scene_floors, "straight", tmp_path)
    recipe = floors_recipe(tmp_path, scene_floors, "straight", jsonl=flat, overrides={"on_error": "skip"})
    code, err, stdout = run_cli(capsys, "build", recipe)
    # going up, the flat walk runs into the steps; going down, it floats, which renders a real view
    assert code == 0, err
    info = json.loads((tmp_path / "out" / "meta" / "info.json").read_text())
    manifest = json.loads((tmp_path / "out" / "meta" / "manifest.json").read_text())
    assert info["skipped_episodes"] == 1 and info["counts"]["episodes"] == 1
    (skipped,) = manifest["skipped_episodes"]
    assert skipped["episode_id"] == "straight-1" and "inside the scene's geometry" in skipped["reason"]


def test_the_demo_build_has_no_camera_inside_geometry_and_no_skip_count(tmp_path, capsys):
    code, err, _ = run_cli(capsys, "build", small_recipe(tmp_path, {"inputs.synthetic.episodes": 2}))
    assert code == 0, err
    assert "skipped_episodes" not in json.loads((tmp_path / "out" / "meta" / "info.json").read_text())


def test_inside_geometry_tells_a_camera_in_a_step_or_under_the_floor_from_one_in_the_room(scene_floors):
    collider = Collider(scene_floors["straight"][3], AgentConfig())
    in_the_room, on_a_tread, in_a_step = (0.5, 1.25, 2.0), (3.0, 1.08 + 1.25, 0.5), (3.0, 0.3, 0.5)
    over_feet_in_a_step, under_the_house = (3.0, 1.4, 0.5), (4.0, -0.5, 2.0)
    cameras = [in_the_room, on_a_tread, in_a_step, over_feet_in_a_step, under_the_house]
    np.testing.assert_array_equal(collider.inside_geometry(cameras, SENSOR_HEIGHT_M),
                                  [False, False, True, True, True])


def test_a_room_whose_triangles_face_outward_is_not_taken_for_the_inside_of_a_mesh():
    scene = box_scene(((-3.0, 0.0, -2.5), (3.0, 3.0, 2.5)))   # a closed box: from inside, all backs
    in_the_middle, near_a_wall = (0.0, 1.25, 1.0), (2.8, 1.25, 0.0)
    assert not Collider(scene, AgentConfig()).inside_geometry([in_the_middle, near_a_wall], SENSOR_HEIGHT_M).any()



@pytest.mark.parametrize("body", [AgentConfig(), AgentConfig(radius_m=0.18, height_m=0.88, slide=False)],
                         ids=["r2r_ce", "rxr_ce"])
def test_no_camera_is_refused_where_the_body_stands_on_the_floor_up_to_its_height(scene_demo, scene_floors, body):
    # every free cell of the walkable floor (stairs and the landing under the upper flight included) is
    # somewhere the agent stands; a camera on its axis at any height up to its head sees the room
    from scipy.sparse.csgraph import connected_components

    from dataforge.recovery.navigation import NavGrid
    from dataforge.scenes import load_scene

    scenes_root, _ = scene_demo
    demo = load_scene(next(scenes_root.rglob("*.glb")))
    for scene in (demo, scene_floors["landing"][3]):
        grid = NavGrid.for_scene(scene, body)
        components = connected_components(grid.graph, directed=False)[1]
        floor = grid.cells[components == np.bincount(components).argmax()][::3]
        collider = Collider(scene, body)
        for sensor_height_m in (0.3, body.height_m / 2, body.height_m):
            assert not collider.inside_geometry(floor + [0.0, sensor_height_m, 0.0], sensor_height_m).any()

# ---------------------------------------------------------------------------------------------- the follower

def test_the_follower_stands_on_the_treads_given_the_floor(scene_floors):
    _, episodes_dir, _, scene, layout = scene_floors["straight"]
    up, _ = read_episodes("r2r_ce", episodes_dir, split="floors")
    bare = follow_reference_path(up)   # heights along the path through the tread middles
    assert on_a_surface(layout, np.array([p.position for p in bare.poses])).max() > 0.05
    followed = follow_reference_path(up, floor_heights=Collider(scene, AgentConfig()).floor_heights)
    feet = np.array([p.position for p in followed.poses])
    assert on_a_surface(layout, feet).max() < 1e-3
    assert followed.actions == bare.actions and feet[-1, 1] == pytest.approx(layout.storey_m, abs=1e-4)
    cameras = feet + [0.0, SENSOR_HEIGHT_M, 0.0]
    assert not Collider(scene, AgentConfig()).inside_geometry(cameras, SENSOR_HEIGHT_M).any()


def test_the_follower_refuses_a_pose_with_no_floor_under_it(scene_floors):
    _, episodes_dir, _, scene, _ = scene_floors["straight"]
    up, _ = read_episodes("r2r_ce", episodes_dir, split="floors")
    with pytest.raises(ValueError, match=r"episode 1: step \d+: no floor under the follower"):
        follow_reference_path(up, floor_heights=lambda points: np.where(points[:, 0] > 3.0, np.nan, 0.0))


# ---------------------------------------------------------------------------------------------- recovery

def recovery_counts(folder, capsys, scene_floors, kind, rollouts, overrides=None) -> dict:
    """meta/info.json's recovery counts of a build of the ``kind`` scene's R2R-CE episodes with recovery."""
    recipe = floors_recipe(folder, scene_floors, kind, fmt="r2r_ce", overrides={
        "recovery.enabled": True, "recovery.rollouts": rollouts, **(overrides or {})})
    code, err, _ = run_cli(capsys, "build", recipe)
    assert code == 0, err
    return json.loads((folder / "out" / "meta" / "info.json").read_text())["recovery"]["counts"]


def test_recovery_on_a_step_too_high_says_where_the_body_cannot_follow(tmp_path, capsys, scene_floors):
    counts = recovery_counts(tmp_path, capsys, scene_floors, "high_step", rollouts=2)
    assert counts["dropped"] == {"no_route": 4} and counts["kept"] == 0
    assert [line.split(":")[0] for line in counts["no_route_at"]] == ["episode 1", "episode 2"]
    assert all("climbing at most 0.2 m" in line for line in counts["no_route_at"])


@pytest.mark.parametrize("kind, max_climb_m", [("straight", 0.2), ("landing", 0.2), ("landing", 0.3)])
def test_recovery_rollouts_on_the_stairs_are_all_kept(tmp_path, capsys, scene_floors, kind, max_climb_m):
    counts = recovery_counts(tmp_path, capsys, scene_floors, kind, rollouts=1,
                             overrides={"recovery.agent.max_climb_m": max_climb_m})
    assert counts["kept"] == 2 and counts["dropped"] == {} and counts["no_route_at"] == []
