import copy
import gzip
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dataforge.actions import FORWARD, LEFT, LOOK_DOWN, LOOK_UP, RIGHT, STOP
from dataforge.errors import InputError
from dataforge.trajectories import (Episode, read_episodes, read_jsonl, read_r2r_ce, read_rxr_ce, replay,
                                    pose_arrays)
from dataforge.trajectories.jsonl import REPORT_LINES

DOCS = Path(__file__).resolve().parents[1] / "docs" / "jsonl_format.md"


def r2r_split(traj_write, records, gt=None, split="val_seen", folder="r2r"):
    """Write an R2R-CE split as VLN-CE lays it out: <folder>/<split>/<split>.json.gz (+ _gt)."""
    path = traj_write(f"{folder}/{split}/{split}.json.gz", {"episodes": records, "instruction_vocab": {}})
    if gt is not None:
        traj_write(f"{folder}/{split}/{split}_gt.json.gz", gt)
    return path


def rxr_instruction(language, instruction_id):
    return {"instruction_id": instruction_id, "instruction_text": f"text in {language}", "language": language,
            "annotator_id": f"a{instruction_id}", "edit_distance": 0.1,
            "timed_instruction": [{"word": "text", "start_time": 0.5, "end_time": 0.9}, {"word": "in"}]}


def rxr_split(traj_write, traj_vlnce_episode, role="guide", first_id=1):
    """An RxR-CE split as VLN-CE lays it out (rxr/val_seen/val_seen_<role>.json.gz + _gt): four episodes from
    ``first_id`` on, in en-US, hi-IN, te-IN, en-IN; returns the rxr/ folder."""
    records, gt = [], {}
    for episode_id, language in enumerate(["en-US", "hi-IN", "te-IN", "en-IN"], start=first_id):
        record, entry = traj_vlnce_episode(episode_id, turn_deg=30.0,
                                           instruction=rxr_instruction(language, 100 + episode_id))
        records.append(record)
        gt[str(episode_id)] = entry
    traj_write(f"rxr/val_seen/val_seen_{role}.json.gz", {"episodes": records})
    return traj_write(f"rxr/val_seen/val_seen_{role}_gt.json.gz", gt).parents[1]


# ------------------------------------------------------------------------------------------- R2R-CE


def test_r2r_ce_split_reads_episodes_with_ground_truth(tmp_path, traj_write, traj_vlnce_episode):
    record, gt = traj_vlnce_episode(7, turn_deg=15.0)
    r2r_split(traj_write, [record], {"7": gt})
    (ep,) = read_r2r_ce(tmp_path / "r2r", "val_seen")
    assert isinstance(ep, Episode)
    assert (ep.episode_id, ep.trajectory_id, ep.split, ep.scan) == ("7", "77", "val_seen", "synthScan")
    assert ep.instruction == "Walk ahead, veer left, then right and stop."
    assert ep.start.yaw == 0.0 and ep.start.position.tolist() == [1.0, 0.5, 2.0]
    assert ep.actions == (1, 1, 2, 1, 3, 1, 0) and ep.locations.shape == (5, 3)
    assert ep.goals.shape == (1, 3) and ep.goal_radius == 3.0 and ep.reference_path.shape == (3, 3)
    assert (ep.forward_step_m, ep.turn_step_deg, ep.source) == (0.25, 15.0, "oracle")
    assert ep.extra == {"geodesic_distance": 1.1}


def test_a_ground_truth_key_given_twice_keeps_its_last_entry_as_json_load_does(tmp_path, traj_write,
                                                                               traj_vlnce_episode):
    record, gt = traj_vlnce_episode(7, turn_deg=15.0)
    first = {**gt, "actions": [1, 1, 1, 1, 0]}
    r2r_split(traj_write, [record])
    text = '{"7": %s, "8": %s, "7": %s}' % (json.dumps(first), json.dumps(gt), json.dumps(gt))
    traj_write("r2r/val_seen/val_seen_gt.json.gz", gzip.compress(text.encode()))
    assert json.loads(text)["7"] == gt
    (ep,) = read_r2r_ce(tmp_path / "r2r", "val_seen")
    assert ep.actions == tuple(gt["actions"])


def test_r2r_ce_path_may_be_the_split_folder_or_the_file(traj_write, traj_vlnce_episode):
    record, gt = traj_vlnce_episode()
    file = r2r_split(traj_write, [record], {"7": gt}, split="train")
    for path, split in [(file, None), (file.parent, None), (file.parent.parent, "train")]:
        (ep,) = read_r2r_ce(path, split)
        assert ep.split == "train" and ep.actions is not None


def test_r2r_ce_without_ground_truth_has_no_actions(tmp_path, traj_write, traj_vlnce_episode):
    record, _ = traj_vlnce_episode()
    other, gt = traj_vlnce_episode(8)
    file = r2r_split(traj_write, [record, other], {"8": gt})
    first, second = read_r2r_ce(file)
    assert first.actions is None and first.locations is None
    assert second.actions is not None
    (tmp_path / "r2r/val_seen/val_seen_gt.json.gz").unlink()
    assert all(ep.actions is None for ep in read_r2r_ce(file))


def test_r2r_ce_reader_streams(traj_write, traj_vlnce_episode):
    record, gt = traj_vlnce_episode()
    bad = copy.deepcopy(record)
    bad["episode_id"], bad["start_rotation"] = 8, [0, 0, 0, 2]
    episodes = read_r2r_ce(r2r_split(traj_write, [record, bad], {"7": gt}))
    assert next(episodes).episode_id == "7"  # the first episode arrives before the bad one is looked at
    with pytest.raises(InputError):
        next(episodes)


def test_missing_split_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no val_seen.json.gz"):
        read_r2r_ce(tmp_path, "val_seen")
    with pytest.raises(InputError, match="file not found"):
        read_r2r_ce(tmp_path / "nope.json.gz")


def mutate(obj, path, value):
    *parents, last = path
    for key in parents:
        obj = obj[key]
    if value is DELETE:
        del obj[last]
    else:
        obj[last] = value


DELETE = object()
NAN = float("nan")
EPISODE = "episodes[0] (episode_id=7)"

MALFORMED_EPISODES = [
    # (where, path into the record or gt entry, new value, expected field, expected message part)
    ("record", ["start_rotation"], [0, 0, 0, 2], f"{EPISODE}.start_rotation", "not unit length"),
    ("record", ["start_rotation"], [0.3, 0, 0, 0.954], f"{EPISODE}.start_rotation", "not a pure yaw"),
    ("record", ["start_rotation"], [0, 1, 0], f"{EPISODE}.start_rotation", "quaternion"),
    ("record", ["start_position"], [NAN, 0, 0], f"{EPISODE}.start_position", "not finite"),
    ("record", ["start_position"], [1, "2", 3], f"{EPISODE}.start_position", "expected [x, y, z]"),
    ("record", ["scene_id"], DELETE, f"{EPISODE}.scene_id", "missing"),
    ("record", ["scene_id"], 5, f"{EPISODE}.scene_id", "expected a string"),
    ("record", ["episode_id"], DELETE, "episodes[0].episode_id", "missing"),
    ("record", ["episode_id"], True, "episodes[0].episode_id", "integer or a non-empty string"),
    ("record", ["goals", 0, "radius"], -1, f"{EPISODE}.goals[0].radius", "positive"),
    ("record", ["goals", 0, "position"], [1, 2, math.inf], f"{EPISODE}.goals[0].position", "not finite"),
    ("record", ["reference_path", 1], [1, 2], f"{EPISODE}.reference_path[1]", "expected [x, y, z]"),
    ("record", ["instruction", "instruction_text"], DELETE, f"{EPISODE}.instruction.instruction_text",
     "missing"),
    ("record", ["instruction"], "go", f"{EPISODE}.instruction", "expected an object"),
    ("gt", ["actions", 2], 7, '["7"].actions[2]', "unknown action id 7"),
    ("gt", ["actions", 2], 1.0, '["7"].actions[2]', "unknown action id"),
    ("gt", ["actions", 6], 2, '["7"].actions[6]', "expected STOP"),
    ("gt", ["locations", 4], DELETE, '["7"].locations', "4 locations for 4 forward actions"),
    ("gt", ["locations", 0], [1.0, 0.8, 2.0], '["7"].locations[0]', "from the start position"),
    ("gt", ["locations", 3], [0.0, 0.5, 1.0], '["7"].locations[3]', "more than twice the 0.25 m"),
    ("gt", ["locations", 3], [0.0, NAN, 1.0], '["7"].locations[3]', "not finite"),
    ("gt", ["forward_steps"], 5, '["7"].forward_steps', "4 forwards"),
    ("gt", ["actions"], DELETE, '["7"].actions', "missing"),
]


@pytest.mark.parametrize("where, path, value, field, message", MALFORMED_EPISODES)
def test_malformed_episode_names_file_episode_and_field(traj_write, traj_vlnce_episode, where, path, value,
                                                        field, message):
    record, gt = traj_vlnce_episode(7, turn_deg=15.0)
    mutate(record if where == "record" else gt, path, value)
    file = r2r_split(traj_write, [record], {"7": gt})
    with pytest.raises(InputError) as err:
        list(read_r2r_ce(file))
    expected_file = file.name if where == "record" else "val_seen_gt.json.gz"
    assert Path(err.value.file).name == expected_file
    assert err.value.field == field
    assert message in err.value.message
    assert str(err.value).startswith(f"{err.value.file}: {field}: ") and "\n" not in str(err.value)


def test_duplicate_episode_ids_are_rejected(traj_write, traj_vlnce_episode):
    record, _ = traj_vlnce_episode(7)
    with pytest.raises(InputError) as err:
        list(read_r2r_ce(r2r_split(traj_write, [record, record])))
    assert err.value.field == "episodes[1] (episode_id=7).episode_id" and "duplicate" in err.value.message


@pytest.mark.parametrize("content, message", [
    (b"not gzip at all", "cannot read"),
    (gzip.compress(b'{"episodes": [')[:-6], "cannot read"),
    (gzip.compress(b'{"episodes": [}'), "invalid JSON"),
    (gzip.compress(b"\xff\xfe\xfa"), "not UTF-8"),
    (gzip.compress(b"[1, 2]"), "expected an object"),
    (gzip.compress(b'{"episodes": {}}'), "expected a list"),
    (gzip.compress(b'{"instruction_vocab": {}}'), "missing"),
], ids=["not-gzip", "truncated", "bad-json", "not-utf8", "list", "episodes-not-list", "no-episodes"])
def test_unreadable_episode_file_is_an_input_error(traj_write, content, message):
    file = traj_write("bad/val_seen.json.gz", content)
    with pytest.raises(InputError) as err:
        list(read_r2r_ce(file))
    assert Path(err.value.file) == file and message in err.value.message


def test_unreadable_ground_truth_is_an_input_error(traj_write, traj_vlnce_episode):
    record, _ = traj_vlnce_episode()
    file = r2r_split(traj_write, [record], [])
    with pytest.raises(InputError, match="val_seen_gt.json.gz: expected an object"):
        list(read_r2r_ce(file))


# ------------------------------------------------------------------------------------------- RxR-CE


def test_rxr_ce_reads_multilingual_instructions_with_30_degree_turns(traj_write, traj_vlnce_episode):
    root = rxr_split(traj_write, traj_vlnce_episode)
    episodes = list(read_rxr_ce(root, "val_seen"))
    assert [ep.extra["language"] for ep in episodes] == ["en-US", "hi-IN", "te-IN", "en-IN"]
    ep = episodes[0]
    assert ep.instruction == "text in en-US" and ep.turn_step_deg == 30.0 and ep.split == "val_seen"
    assert ep.extra == {"role": "guide", "language": "en-US", "instruction_id": "101", "annotator_id": "a101",
                        "edit_distance": 0.1, "geodesic_distance": 1.1}
    # the synthetic locations were laid out for 30 degree turns: replay ends where the log does
    positions, yaws = pose_arrays(replay(ep))
    np.testing.assert_allclose(positions[-1], ep.locations[-1])
    np.testing.assert_allclose(np.degrees(yaws[3]), 30.0)


def test_rxr_ce_filters_languages_and_selects_the_role(traj_write, traj_vlnce_episode):
    root = rxr_split(traj_write, traj_vlnce_episode, role="follower")
    english = read_rxr_ce(root, "val_seen", role="follower", languages=["en-US", "en-IN"])
    assert [ep.episode_id for ep in english] == ["1", "4"]
    assert [ep.extra["role"] for ep in read_rxr_ce(root / "val_seen", role="follower", languages="te-IN")] == [
        "follower"]
    file = root / "val_seen" / "val_seen_follower.json.gz"
    assert {ep.split for ep in read_rxr_ce(file, role="follower")} == {"val_seen"}
    with pytest.raises(InputError, match="no val_seen_guide.json.gz"):
        read_rxr_ce(root, "val_seen")


@pytest.mark.parametrize("options, field", [
    ({"languages": ["en-GB"]}, "languages"),
    ({"languages": []}, "languages"),
    ({"role": "leader"}, "role"),
])
def test_rxr_ce_rejects_unknown_options(tmp_path, options, field):
    with pytest.raises(InputError) as err:
        read_rxr_ce(tmp_path, "val_seen", **options)
    assert err.value.field == field


def test_rxr_ce_reads_both_roles_into_one_build_recording_each_role(traj_write, traj_vlnce_episode):
    rxr_split(traj_write, traj_vlnce_episode, role="guide")
    root = rxr_split(traj_write, traj_vlnce_episode, role="follower", first_id=11)
    both = list(read_rxr_ce(root, "val_seen", role="*"))  # VLN-CE's ROLES: "*", guide first
    assert [(ep.episode_id, ep.extra["role"]) for ep in both] == [
        ("1", "guide"), ("2", "guide"), ("3", "guide"), ("4", "guide"),
        ("11", "follower"), ("12", "follower"), ("13", "follower"), ("14", "follower")]
    listed = read_rxr_ce(root, "val_seen", role=["follower", "guide"], languages=["te-IN"])
    assert [(ep.episode_id, ep.extra["role"]) for ep in listed] == [("13", "follower"), ("3", "guide")]


def test_rxr_ce_roles_must_not_share_episode_ids(traj_write, traj_vlnce_episode):
    rxr_split(traj_write, traj_vlnce_episode, role="guide")
    root = rxr_split(traj_write, traj_vlnce_episode, role="follower", first_id=4)
    with pytest.raises(InputError) as err:
        list(read_rxr_ce(root, "val_seen", role="*"))
    assert Path(err.value.file).name == "val_seen_follower.json.gz"
    assert err.value.field == "episodes[0] (episode_id=4).episode_id"
    assert "val_seen_guide.json.gz has it too" in err.value.message


def test_rxr_ce_reads_several_roles_from_a_folder_only(traj_write, traj_vlnce_episode):
    root = rxr_split(traj_write, traj_vlnce_episode, role="follower")
    file = root / "val_seen" / "val_seen_follower.json.gz"
    for role, message in (("*", "2 roles cannot be read from one file"),
                          ("guide", "this is a follower file, but the role to read is 'guide'")):
        with pytest.raises(InputError) as err:
            read_rxr_ce(file, role=role)
        assert (err.value.field, Path(err.value.file)) == ("role", file) and message in err.value.message


def test_rxr_ce_keeps_the_timed_instruction_and_tokens_when_asked(traj_write, traj_vlnce_episode):
    record, gt = traj_vlnce_episode(1, instruction={**rxr_instruction("en-US", 9), "instruction_tokens": [4, 7]})
    traj_write("rxr/val_seen/val_seen_guide.json.gz", {"episodes": [record]})
    root = traj_write("rxr/val_seen/val_seen_guide_gt.json.gz", {"1": gt}).parents[1]
    (plain,) = read_rxr_ce(root, "val_seen")
    assert "timed_instruction" not in plain.extra and "instruction_tokens" not in plain.extra
    (ep,) = read_rxr_ce(root, "val_seen", instruction_fields=["timed_instruction", "instruction_tokens"])
    assert ep.extra["timed_instruction"] == [{"word": "text", "start_time": 0.5, "end_time": 0.9},
                                             {"word": "in", "start_time": None, "end_time": None}]
    assert ep.extra["instruction_tokens"] == ["4", "7"]   # RxR-CE's tokens are strings (VLN-CE: List[str])
    with pytest.raises(InputError) as err:
        read_rxr_ce(root, "val_seen", instruction_fields=["timed_instructions"])
    assert err.value.field == "instruction_fields"


def test_rxr_ce_takes_string_tokens_as_vln_ce_declares_them(traj_write, traj_vlnce_episode):
    record, gt = traj_vlnce_episode(1, instruction={**rxr_instruction("en-US", 9),
                                                    "instruction_tokens": ["walk", "to", "the", "sofa"]})
    traj_write("rxr/val_seen/val_seen_guide.json.gz", {"episodes": [record]})
    root = traj_write("rxr/val_seen/val_seen_guide_gt.json.gz", {"1": gt}).parents[1]
    (ep,) = read_rxr_ce(root, "val_seen", instruction_fields=["instruction_tokens"])
    assert ep.extra["instruction_tokens"] == ["walk", "to", "the", "sofa"]


@pytest.mark.parametrize("field, value, where", [
    ("timed_instruction", [{"word": "go", "start_time": "0.5"}], "timed_instruction[0].start_time"),
    ("timed_instruction", [{"start_time": 0.5}], "timed_instruction[0].word"),
    ("instruction_tokens", ["go", 3], "instruction_tokens"),
    ("instruction_tokens", [1.5], "instruction_tokens"),
])
def test_rxr_ce_bad_optional_instruction_field_names_it(traj_write, traj_vlnce_episode, field, value, where):
    record, _ = traj_vlnce_episode(2, instruction={**rxr_instruction("en-US", 9), field: value})
    file = traj_write("rxr3/val_seen_guide.json.gz", {"episodes": [record]})
    with pytest.raises(InputError) as err:
        list(read_rxr_ce(file, instruction_fields=[field]))
    assert err.value.field == f"episodes[0] (episode_id=2).instruction.{where}"


def test_rxr_ce_looks_pitch_the_sensors_and_leave_the_body(traj_write, traj_vlnce_episode):
    # LOOK_UP / LOOK_DOWN (4, 5) are in RxR-CE's action space (VLN-CE rxr_vlnce_english_task.yaml, TILT_ANGLE
    # 30) and its recollection trainer steps whatever ids the gt file holds: they replay as sensor pitch
    record, gt = traj_vlnce_episode(1, instruction=rxr_instruction("en-US", 9))
    gt["actions"] = [FORWARD, LOOK_UP, LOOK_UP, FORWARD, LEFT, FORWARD, LOOK_DOWN, RIGHT, FORWARD, STOP]
    traj_write("rxr/val_seen/val_seen_guide.json.gz", {"episodes": [record]})
    root = traj_write("rxr/val_seen/val_seen_guide_gt.json.gz", {"1": gt}).parents[1]
    (ep,) = read_rxr_ce(root, "val_seen")
    poses = replay(ep)
    assert [round(math.degrees(p.pitch)) for p in poses] == [0, 0, 30, 60, 60, 60, 60, 30, 30, 30]
    positions, yaws = pose_arrays(poses)
    np.testing.assert_allclose(positions[-1], ep.locations[-1])  # the looks moved nothing
    np.testing.assert_allclose(positions[1:4], [ep.locations[1]] * 3)
    np.testing.assert_allclose(np.degrees(yaws[5]), 30.0)
    with pytest.raises(InputError) as err:
        list(read_rxr_ce(root, "val_seen", tilt_deg=None))
    assert err.value.field == '["1"].actions[1]' and "look_up (4) in an action space without looks" in \
        err.value.message


def test_r2r_ce_refuses_looks_naming_the_gt_file_and_action(tmp_path, traj_write, traj_vlnce_episode):
    record, gt = traj_vlnce_episode(7, turn_deg=15.0)
    gt["actions"] = [1, 1, 2, 5, 1, 3, 1, 0]
    r2r_split(traj_write, [record], {"7": gt})
    with pytest.raises(InputError) as err:
        list(read_r2r_ce(tmp_path / "r2r", "val_seen"))
    assert Path(err.value.file).name == "val_seen_gt.json.gz" and err.value.field == '["7"].actions[3]'
    assert err.value.message.startswith("look_down (5) in an action space without looks")


def test_r2r_ce_keeps_instruction_tokens_when_asked(tmp_path, traj_write, traj_vlnce_episode):
    record, gt = traj_vlnce_episode(7, turn_deg=15.0)
    record["instruction"]["instruction_tokens"] = [12, 5, 0, 0]
    r2r_split(traj_write, [record], {"7": gt})
    (ep,) = read_r2r_ce(tmp_path / "r2r", "val_seen", instruction_fields=["instruction_tokens"])
    assert ep.extra == {"geodesic_distance": 1.1, "instruction_tokens": [12, 5, 0, 0]}
    with pytest.raises(InputError) as err:
        read_r2r_ce(tmp_path / "r2r", "val_seen", instruction_fields=["timed_instruction"])
    assert err.value.field == "instruction_fields" and "['instruction_tokens']" in err.value.message
    record["instruction"]["instruction_tokens"] = ["walk", "ahead"]   # R2R-CE's are vocabulary ids
    r2r_split(traj_write, [record], {"7": gt})
    with pytest.raises(InputError) as err:
        list(read_r2r_ce(tmp_path / "r2r", "val_seen", instruction_fields=["instruction_tokens"]))
    assert err.value.field.endswith("instruction.instruction_tokens") and "integer token ids" in err.value.message


def test_rxr_ce_instruction_needs_its_fields(traj_write, traj_vlnce_episode):
    instruction = rxr_instruction("en-US", 5)
    del instruction["language"]
    record, _ = traj_vlnce_episode(3, instruction=instruction)
    file = traj_write("rxr2/val_unseen_guide.json.gz", {"episodes": [record]})
    with pytest.raises(InputError) as err:
        list(read_rxr_ce(file.parent, "val_unseen"))
    assert err.value.field == "episodes[0] (episode_id=3).instruction.language"


# ------------------------------------------------------------------------------------------- JSONL


def jsonl_line(episode_id="a", **fields):
    line = {"episode_id": episode_id, "scene_id": "mp3d/s/s.glb", "instruction": "go"}
    line.update(fields)
    return line


def as_pose(position, yaw_deg):
    half = math.radians(yaw_deg) / 2
    return {"position": position, "rotation": [0.0, math.sin(half), 0.0, math.cos(half)]}


def test_jsonl_poses_alone_give_inferred_actions(traj_write):
    poses = [as_pose([0, 0, 0], 0), as_pose([0, 0, 0], 15), as_pose([0, 0, 0], 0), as_pose([0, 0.1, -0.2], 0)]
    (ep,) = read_jsonl(traj_write("runs/dagger.jsonl", [jsonl_line(poses=poses, source="dagger")]))
    assert ep.actions == (LEFT, 3, FORWARD, STOP)
    assert ep.split == "dagger" and ep.source == "dagger" and ep.start.position.tolist() == [0, 0, 0]
    assert replay(ep) == list(ep.poses)


@pytest.mark.parametrize("name", ["runs/many.jsonl", "runs/many.jsonl.gz"])
def test_jsonl_reading_tells_how_far_into_the_file_it_is(traj_write, name):
    lines = [jsonl_line(actions=[FORWARD, STOP], episode_id=str(i), start_position=[0, 0, i],
                        start_rotation=[0, 0, 0, 1]) for i in range(1000)]
    path, told = traj_write(name, lines), []
    episodes = list(read_jsonl(path, on_read=lambda *report: told.append(report)))
    assert len(episodes) == 1000
    size = path.stat().st_size
    assert {(p, total) for p, _, total in told} == {(path, size)}
    positions = [position for _, position, _ in told]
    assert len(told) == 1000 // REPORT_LINES + 1 and positions == sorted(positions) and positions[-1] == size


def test_jsonl_actions_alone_are_dead_reckoned(traj_write):
    line = jsonl_line(actions=[LEFT] * 6 + [FORWARD, STOP], start_position=[1, 0, 1],
                      start_rotation=[0, 0, 0, 1], goals=[{"position": [0, 0, 1], "radius": 1.0}],
                      split="train", extra={"round": 2})
    (ep,) = read_jsonl(traj_write("x.jsonl.gz", [line]), turn_deg=15.0)
    positions, _ = pose_arrays(replay(ep))
    np.testing.assert_allclose(positions[-1], [0.75, 0, 1], atol=1e-12)  # 90 degrees left faces -X
    assert (ep.split, ep.source, ep.extra, ep.goal_radius) == ("train", "jsonl", {"round": 2}, 1.0)


def test_jsonl_poses_and_actions_must_agree(traj_write):
    poses = [as_pose([0, 0, 0], 0), as_pose([0, 0, -0.25], 0)]
    (ep,) = read_jsonl(traj_write("ok.jsonl", [jsonl_line(poses=poses, actions=[FORWARD, STOP])]))
    assert ep.actions == (FORWARD, STOP)
    with pytest.raises(InputError) as err:
        list(read_jsonl(traj_write("bad.jsonl", [jsonl_line(poses=poses, actions=[LEFT, STOP])])))
    assert err.value.field == "line 1 (episode_id=a).poses[1]"
    assert "does not follow from the previous pose by action 2 (left)" in err.value.message


def test_jsonl_looks_need_a_tilt_step_and_keep_the_body_still(traj_write):
    poses = [as_pose([0, 0, 0], 0), as_pose([0, 0, 0], 0), as_pose([0, 0, -0.25], 0)]
    line = jsonl_line(poses=poses, actions=[LOOK_DOWN, FORWARD, STOP])
    (ep,) = read_jsonl(traj_write("looks.jsonl", [line]), tilt_deg=30.0)
    assert [round(math.degrees(p.pitch)) for p in replay(ep)] == [0, -30, -30]
    with pytest.raises(InputError) as err:
        list(read_jsonl(traj_write("no_tilt.jsonl", [line])))
    assert err.value.field == "line 1 (episode_id=a).actions[0]"
    moved = jsonl_line(poses=[poses[0], poses[2]], actions=[LOOK_UP, STOP])
    with pytest.raises(InputError) as err:
        list(read_jsonl(traj_write("moved.jsonl", [moved]), tilt_deg=30.0))
    assert err.value.field == "line 1 (episode_id=a).poses[1]"
    assert "does not follow from the previous pose by action 4 (look_up)" in err.value.message


def test_jsonl_documented_example_parses(traj_write):
    example = re.search(r"```json\n(.*?)```", DOCS.read_text(), re.S).group(1)
    (ep,) = read_jsonl(traj_write("doc.jsonl", example.replace("\n", " ").encode()))
    assert ep.actions == (LEFT, FORWARD, STOP) and ep.source == "dagger" and ep.extra == {"round": 2}


@pytest.mark.parametrize("lines, field, message", [
    ([b'{"episode_id": "a"', b""], "line 1", "invalid JSON"),
    ([json.dumps(jsonl_line()).encode()], "line 1 (episode_id=a).actions", "give per-step poses"),
    ([json.dumps(jsonl_line(actions=[1, 0])).encode()], "line 1 (episode_id=a).start_position", "missing"),
    ([b"", json.dumps(jsonl_line(poses=[as_pose([0, 0, 0], 0), {"position": [0, 0, 0], "rotation": [1, 0, 0, 0]}]
                                 )).encode()], "line 2 (episode_id=a).poses[1].rotation", "not a pure yaw"),
    ([json.dumps(jsonl_line(poses=[as_pose([0, 0, 0], 0), as_pose([0, 0, 0], 45)])).encode()],
     "line 1 (episode_id=a).poses[1]", "turned 45.0 degrees"),
    ([json.dumps(jsonl_line(poses=[as_pose([0, 0, 0], 0)], actions=[1, 0])).encode()],
     "line 1 (episode_id=a).poses", "1 poses for 2 actions"),
    ([json.dumps(jsonl_line(poses=[as_pose([0, 0, 0], 0)], start_position=[1, 0, 0],
                            start_rotation=[0, 0, 0, 1])).encode()], "line 1 (episode_id=a).poses[0]",
     "from the start pose"),
    ([json.dumps(jsonl_line(poses=[as_pose([0, 0, 0], 0)])).encode()] * 2, "line 2 (episode_id=a).episode_id",
     "duplicate"),
    ([json.dumps(jsonl_line(poses=[as_pose([0, 0, 0], 0)], extra=[1])).encode()], "line 1 (episode_id=a).extra",
     "expected an object"),
    ([b"[1, 2]"], "line 1", "expected an object"),
])
def test_malformed_jsonl_line_names_line_episode_and_field(traj_write, lines, field, message):
    file = traj_write("bad.jsonl", b"\n".join(lines) + b"\n")
    with pytest.raises(InputError) as err:
        list(read_jsonl(file))
    assert Path(err.value.file) == file and err.value.field == field and message in err.value.message


def test_on_invalid_receives_each_malformed_line_and_the_reading_goes_on(traj_write):
    good = [as_pose([0, 0, 0], 0)]
    lines = [json.dumps(jsonl_line("a", poses=good)), json.dumps(jsonl_line("b")), '{"episode_id": "c"',
             json.dumps(jsonl_line("d", poses=good))]
    rejected = []
    file = traj_write("mixed.jsonl", "\n".join(lines).encode())
    episodes = list(read_jsonl(file, on_invalid=rejected.append))
    assert [e.episode_id for e in episodes] == ["a", "d"]
    assert [err.field for err in rejected] == ["line 2 (episode_id=b).actions", "line 3"]


def test_corrupt_gzipped_jsonl_is_an_input_error(traj_write):
    with pytest.raises(InputError, match="cannot read"):
        list(read_jsonl(traj_write("bad.jsonl.gz", b"plain text")))


# ------------------------------------------------------------------------------------------- dispatch


def test_read_episodes_dispatches_by_format_name(traj_write, traj_vlnce_episode):
    record, gt = traj_vlnce_episode()
    file = r2r_split(traj_write, [record], {"7": gt})
    assert [ep.episode_id for ep in read_episodes("r2r_ce", file.parent)] == ["7"]
    lines = traj_write("a.jsonl", [jsonl_line(actions=[0], start_position=[0, 0, 0], start_rotation=[0, 0, 0, 1])])
    assert [ep.actions for ep in read_episodes("jsonl", lines, split="custom")] == [(STOP,)]


CUSTOM_READER = '''
from dataforge.geometry import Pose
from dataforge.trajectories import Episode

def read(path, count=2):
    for i in range(count):
        yield Episode(episode_id=str(i), trajectory_id="t", scene_id=str(path), split="custom",
                      instruction="go", start=Pose([0, 0, 0], 0.0), actions=(0,))

def read_garbage(path):
    return [1]
'''


def test_read_episodes_plugs_a_custom_reader_by_import_path(tmp_path, monkeypatch):
    (tmp_path / "my_trajectories.py").write_text(CUSTOM_READER)
    monkeypatch.syspath_prepend(str(tmp_path))
    episodes = list(read_episodes("my_trajectories:read", "scene.glb", count=3))
    assert [ep.episode_id for ep in episodes] == ["0", "1", "2"] and episodes[0].scene_id == "scene.glb"
    with pytest.raises(InputError, match="yielded int, not Episode"):
        list(read_episodes("my_trajectories:read_garbage", "x"))


@pytest.mark.parametrize("format, options, field, message", [
    ("r2r", {}, "format", "unknown format 'r2r'"),
    ("no_such_module_xyz:read", {}, "format", "cannot import"),
    ("json:no_such_function", {}, "format", "no function"),
    ("r2r_ce", {"language": "en-US"}, "options", "does not take these options"),
    ("jsonl", {"forward_step": 0}, "forward_step", "positive"),
    ("rxr_ce", {"turn_deg": "30"}, "turn_deg", "positive"),
])
def test_read_episodes_rejects_bad_format_or_options(format, options, field, message):
    with pytest.raises(InputError) as err:
        read_episodes(format, "somewhere", **options)
    assert err.value.field == field and message in err.value.message


# ------------------------------------------------------------------------------------------- fuzzing

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.just(10 ** 400) | st.floats() | st.text(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=5), children, max_size=4),
    max_leaves=12)
FIELD_PATHS = [("record", [key]) for key in ["episode_id", "trajectory_id", "scene_id", "start_position",
                                             "start_rotation", "goals", "instruction", "reference_path", "info"]] + [
    ("record", ["goals", 0]), ("record", ["start_position", 1]), ("record", ["instruction", "instruction_text"]),
    ("gt", ["actions"]), ("gt", ["locations"]), ("gt", ["forward_steps"]), ("gt", ["actions", 3]),
    ("gt", ["locations", 2]), ("gt", ["locations", 2, 0])]
fuzz = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@fuzz
@given(st.lists(st.tuples(st.sampled_from(FIELD_PATHS), json_values | st.just(DELETE)), min_size=1, max_size=3))
def test_fuzzed_fields_only_ever_raise_input_error(traj_write, traj_vlnce_episode, mutations):
    record, gt = traj_vlnce_episode(7, turn_deg=15.0)
    for (where, path), value in mutations:
        try:
            mutate(record if where == "record" else gt, path, value)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed the parent
    file = r2r_split(traj_write, [record], {"7": gt}, folder="fuzz")
    try:
        episodes = list(read_r2r_ce(file))
    except InputError:
        return
    [episode] = episodes  # read as the (mutated) record and its ground truth say, or refused
    assert (episode.episode_id, episode.scene_id, episode.instruction) == (
        str(record["episode_id"]), record["scene_id"], record["instruction"]["instruction_text"])
    np.testing.assert_array_equal(episode.start.position, record["start_position"])
    assert episode.actions == (tuple(gt["actions"]) if episode.episode_id == "7" else None)


@fuzz
@given(st.binary(max_size=200), st.booleans())
def test_fuzzed_bytes_only_ever_raise_input_error(traj_write, content, compress):
    file = traj_write("fuzz_bytes/val_seen.json.gz", gzip.compress(content) if compress else content)
    with pytest.raises(InputError):
        list(read_r2r_ce(file))


@fuzz
@given(st.lists(json_values | st.builds(jsonl_line, actions=json_values, poses=json_values,
                                        start_position=json_values, start_rotation=json_values),
                max_size=4))
def test_fuzzed_jsonl_lines_only_ever_raise_input_error(traj_write, lines):
    file = traj_write("fuzz.jsonl", b"\n".join(json.dumps(line).encode() for line in lines))
    try:
        episodes = list(read_jsonl(file))
    except InputError:
        return
    # every line is an episode, in order, with the line's id, scene and instruction
    assert [(e.episode_id, e.scene_id, e.instruction) for e in episodes] == [
        (str(line["episode_id"]), line["scene_id"], line["instruction"]) for line in lines]


def test_coordinates_and_action_ids_of_number_subclasses_are_read_as_numbers():
    # JSON gives int and float themselves (checked in one pass); a custom reader may give numpy numbers.
    from dataforge.trajectories.fields import FieldError, as_actions, as_points

    points = as_points([[np.float64(1.5), 2, 3.0], [4, np.float64(5.0), 6]], "locations")
    np.testing.assert_array_equal(points, [[1.5, 2, 3], [4, 5, 6]])
    assert as_actions([1, 2, 0], "actions") == (1, 2, 0)
    with pytest.raises(FieldError, match=r"locations\[1\]"):
        as_points([[1, 2, 3], [np.bool_(True), 2, 3]], "locations")
