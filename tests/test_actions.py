import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dataforge.actions import FORWARD, KINDS, LEFT, LOOK_DOWN, LOOK_UP, RIGHT, STOP, future_labels, merge
from dataforge.recipe import ActionsConfig, RecipeError, WordingConfig, recipe_from_dict


def texts(merged):
    return [m.text for m in merged]


def test_seven_forwards_merge_into_75_75_25_cm():
    merged = merge([FORWARD] * 7 + [STOP])
    assert texts(merged) == ["move forward 75 cm", "move forward 75 cm", "move forward 25 cm", "stop"]
    assert [m.count for m in merged] == [3, 3, 1, 1]
    assert [m.start for m in merged] == [0, 3, 6, 7]
    assert [m.amount for m in merged] == [75.0, 75.0, 25.0, None]
    assert [m.unit for m in merged] == ["cm", "cm", "cm", None]


def test_turns_merge_in_degrees_and_runs_break_at_a_change_of_kind():
    merged = merge([LEFT] * 4 + [RIGHT] + [FORWARD] * 2 + [LEFT, STOP])
    assert texts(merged) == ["turn left 45 degrees", "turn left 15 degrees", "turn right 15 degrees",
                             "move forward 50 cm", "turn left 15 degrees", "stop"]
    assert merged[0].to_dict() == {"kind": "left", "amount": 45.0, "unit": "degrees",
                                   "text": "turn left 45 degrees"}


def test_every_stop_stands_alone():
    assert [(m.kind, m.count) for m in merge([STOP, STOP])] == [("stop", 1), ("stop", 1)]


def test_the_actions_settings_set_step_sizes_merge_length_and_wording():
    space = ActionsConfig(forward_step_m=0.2, turn_step_deg=30, max_merge=2,
                          wording=WordingConfig(forward="forward {amount}cm", stop="halt"))
    merged = merge([FORWARD] * 3 + [RIGHT] * 3 + [STOP], space)
    assert texts(merged) == ["forward 40cm", "forward 20cm", "turn right 60 degrees", "turn right 30 degrees",
                             "halt"]


@pytest.mark.parametrize("actions, field", [
    ({"forward_step_m": 0}, "actions.forward_step_m"),
    ({"turn_step_deg": float("nan")}, "actions.turn_step_deg"),
    ({"max_merge": 0}, "actions.max_merge"),
    ({"wording": {"jump": "jump"}}, "actions.wording.jump"),
    ({"wording": {"left": "turn {angle}"}}, "actions.wording.left"),
    ({"tilt_step_deg": 0}, "actions.tilt_step_deg"),
    ({"wording": {"look_up": "look {angle}"}}, "actions.wording.look_up"),
])
def test_bad_actions_settings_are_refused_by_the_recipe_naming_the_key(actions, field):
    with pytest.raises(RecipeError) as err:
        recipe_from_dict({"inputs": {"format": "synthetic"}, "actions": actions}, ".")
    assert {p.path for p in err.value.problems} == {field}


def test_unknown_action_id_is_rejected():
    with pytest.raises(ValueError, match="unknown action id 6"):
        merge([FORWARD, 6, STOP])


def test_looks_merge_as_turns_do_in_tilt_steps():
    # RxR-CE (VLN-CE rxr_vlnce_english_task.yaml): TURN_ANGLE 30, TILT_ANGLE 30
    space = ActionsConfig(turn_step_deg=30, tilt_step_deg=30)
    merged = merge([LOOK_UP] * 4 + [LEFT, LOOK_DOWN, STOP], space)
    assert texts(merged) == ["look up 90 degrees", "look up 30 degrees", "turn left 30 degrees",
                             "look down 30 degrees", "stop"]
    assert merged[0].to_dict() == {"kind": "look_up", "amount": 90.0, "unit": "degrees",
                                   "text": "look up 90 degrees"}
    worded = ActionsConfig(tilt_step_deg=15, wording=WordingConfig(look_down="tilt down {amount}"))
    assert texts(merge([LOOK_DOWN, STOP], worded)) == ["tilt down 15", "stop"]


def test_a_look_needs_an_action_space_with_a_tilt_step():
    with pytest.raises(ValueError, match="without a tilt step"):
        merge([LOOK_UP, STOP])


def test_future_labels_start_with_the_current_action_and_pad_with_stop():
    merged = merge([LEFT] * 2 + [FORWARD] * 4 + [STOP])
    assert texts(future_labels(merged, 0)) == ["turn left 30 degrees", "move forward 75 cm", "move forward 25 cm"]
    assert texts(future_labels(merged, 2, k=3)) == ["move forward 25 cm", "stop", "stop"]
    assert texts(future_labels(merged, 3, k=2)) == ["stop", "stop"]
    assert future_labels(merged, 1, k=5)[-1].to_dict() == {"kind": "stop", "amount": None, "unit": None,
                                                           "text": "stop"}


def test_future_labels_of_a_trajectory_without_stop_pad_with_a_worded_stop():
    space = ActionsConfig(wording=WordingConfig(stop="halt"))
    labels = future_labels(merge([FORWARD, FORWARD], space), 0, k=2, space=space)
    assert [(m.kind, m.text, m.start) for m in labels] == [("forward", "move forward 50 cm", 0), ("stop", "halt", 2)]


def test_future_labels_reject_a_step_outside_the_trajectory():
    with pytest.raises(IndexError):
        future_labels(merge([FORWARD, STOP]), 2)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.sampled_from([FORWARD, LEFT, RIGHT, LOOK_UP, LOOK_DOWN, STOP]), max_size=60), st.integers(1, 5))
def test_merged_steps_cover_the_primitives_in_order(actions, max_merge):
    merged = merge(actions, ActionsConfig(max_merge=max_merge, tilt_step_deg=30))
    assert sum(m.count for m in merged) == len(actions)
    position = 0
    for m in merged:
        assert m.start == position
        assert {KINDS[a] for a in actions[m.start:m.start + m.count]} == {m.kind}
        assert 1 <= m.count <= (1 if m.kind == "stop" else max_merge)
        position += m.count
    # a chunk shorter than max_merge is only ever followed by a different kind (or nothing)
    for a, b in zip(merged, merged[1:]):
        if a.kind == b.kind and a.kind != "stop":
            assert a.count == max_merge
