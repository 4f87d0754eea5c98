import numpy as np
import pytest

from dataforge.history import history_indices, reasoning_indices


def test_indices_spread_uniformly_over_the_steps_before_t():
    # linspace(0, 19, 8) = 0, 2.71, 5.43, 8.14, 10.86, 13.57, 16.29, 19
    assert history_indices(20, 8).tolist() == [0, 3, 5, 8, 11, 14, 16, 19]
    assert history_indices(8, 8).tolist() == list(range(8))


def test_rounding_is_half_up():
    # linspace(0, 3, 3) = 0, 1.5, 3
    assert history_indices(4, 3).tolist() == [0, 2, 3]


def test_short_history_pads_or_repeats():
    assert history_indices(3, 8).tolist() == [0, 1, 2]
    assert history_indices(3, 8, policy="repeat").tolist() == [0, 0, 1, 1, 1, 1, 2, 2]
    assert history_indices(1, 8, policy="repeat").tolist() == [0] * 8


def test_first_step_has_no_history_under_either_policy():
    assert history_indices(0, 8).tolist() == []
    assert history_indices(0, 8, policy="repeat").tolist() == []


@pytest.mark.parametrize("t", range(1, 40))
@pytest.mark.parametrize("policy", ["pad", "repeat"])
def test_indices_are_sorted_earlier_steps_from_first_to_last(t, policy):
    indices = history_indices(t, 8, policy)
    assert len(indices) == (min(t, 8) if policy == "pad" else 8)
    assert indices.dtype == np.int64
    assert indices[0] == 0 and indices[-1] == t - 1
    assert np.all(np.diff(indices) >= (1 if policy == "pad" else 0))


def test_reasoning_indices_cover_the_whole_path_including_the_stop():
    assert reasoning_indices(20, 8).tolist() == [0, 3, 5, 8, 11, 14, 16, 19]
    assert reasoning_indices(2, 4).tolist() == [0, 1]
    assert reasoning_indices(2, 4, policy="repeat").tolist() == [0, 0, 1, 1]


def test_unknown_policy_is_rejected():
    with pytest.raises(ValueError, match="unknown history policy"):
        history_indices(5, 8, policy="loop")
