"""Streaming the top-level members of large episode files: the same values and the same errors as json.loads."""
import gzip
import json
import random

import pytest

from dataforge.errors import InputError
from dataforge.trajectories import jsonstream, read_episodes
from dataforge.trajectories.fields import FieldError
from dataforge.trajectories.jsonstream import array_items, object_members

DOCUMENT = {
    "instruction_vocab": {"word_list": ["walk", "stop", "caf\u00e9", "\u6a13\u68af"], "n": 4},
    "episodes": [{"episode_id": i, "text": "say \"hi\" \\ then \u00e9\u00e8 \U0001f600", "x": i * 0.1,
                  "big": 12345678901234567890, "e": -1.5e-7, "null": None, "flags": [True, False],
                  "path": [[i, -2.25, 1e3]] * (i % 4)} for i in range(40)],
    "tail": 17,
}


def write(path, text: str):
    path.write_bytes(gzip.compress(text.encode()) if path.suffix == ".gz" else text.encode())
    return path


@pytest.fixture(params=[1, 7, 64, 1 << 20], ids=lambda n: f"chunk{n}")
def chunk(request, monkeypatch):
    """Every test runs with chunks that cut values, numbers, escapes and multi-byte characters anywhere."""
    monkeypatch.setattr(jsonstream, "CHUNK_CHARS", request.param)
    return request.param


@pytest.mark.parametrize("indent", [None, 2])
def test_array_items_are_what_json_loads_gives(tmp_path, chunk, indent):
    path = write(tmp_path / "split.json.gz", json.dumps(DOCUMENT, indent=indent, ensure_ascii=False))
    assert list(array_items(path, "episodes", "episodes")) == DOCUMENT["episodes"]


@pytest.mark.parametrize("suffix", [".json", ".json.gz"])
def test_the_reading_tells_how_far_into_the_file_on_disk_it_is(tmp_path, monkeypatch, suffix):
    monkeypatch.setattr(jsonstream, "CHUNK_CHARS", 4096)
    rng = random.Random(0)  # random digits, so that the gzip too is large enough to be read in several goes
    document = {"episodes": [{"episode_id": i, "x": [rng.random() for _ in range(50)]} for i in range(4000)]}
    path = write(tmp_path / f"episodes{suffix}", json.dumps(document))
    told = []
    items = array_items(path, "episodes", "episodes", on_read=lambda *report: told.append(report))
    assert [item["episode_id"] for item in items] == list(range(4000))
    size = path.stat().st_size
    assert {(p, total) for p, _, total in told} == {(path, size)}
    positions = [position for _, position, _ in told]
    assert len(set(positions)) > 5 and positions == sorted(positions) and positions[-1] == size


def test_object_members_give_each_value_s_own_text(tmp_path, chunk):
    gt = {str(k): {"actions": [1, 2, 0], "locations": [[k, 0.5, -k]]} for k in random.Random(0).sample(range(99), 20)}
    path = write(tmp_path / "gt.json", json.dumps(gt, indent=1))
    members = list(object_members(path))
    assert [key for key, _ in members] == list(gt)   # file order, which is not sorted
    assert {key: json.loads(text) for key, text in members} == gt


@pytest.mark.parametrize("text", [
    '{"episodes": [{"episode_id": 1}, {"episode_id": 2,}]}',     # a trailing comma
    '{"episodes": [{"episode_id": 1}\n {"episode_id": 2}]}',     # a missing comma
    '{"episodes": [{"episode_id": 1},\n\n  {"episode_id": tru}]}',
    '{"a": 1\n "episodes": []}',
    '{"episodes": [1, 2]} {}',                                    # extra data
    '{"episodes": [1, 2',                                         # cut short
    '{1: []}',
    '',
])
def test_broken_json_gives_json_loads_reason_line_and_column(tmp_path, chunk, text):
    path = write(tmp_path / "split.json", text)
    with pytest.raises(json.JSONDecodeError) as expected:
        json.loads(text)
    with pytest.raises(InputError) as caught:
        list(array_items(path, "episodes", "episodes"))
    error = expected.value
    assert caught.value.file == str(path) and caught.value.field == ""
    assert caught.value.message == f"invalid JSON: {error.msg} at line {error.lineno} column {error.colno}"


@pytest.mark.parametrize("text, field, message", [
    ('{"instruction_vocab": {}}', "episodes", "missing"),
    ('{"episodes": {"1": {}}}', "episodes", "expected a list of episodes"),
    ('[{"episode_id": 1}]', "", "expected an object, got a list"),
])
def test_a_file_of_the_wrong_shape_is_a_field_error(tmp_path, text, field, message):
    with pytest.raises(FieldError) as caught:
        list(array_items(write(tmp_path / "split.json", text), "episodes", "episodes"))
    assert (caught.value.field, caught.value.message) == (field, message)


def test_an_r2r_ce_split_reads_its_ground_truth_in_any_order(tmp_path, traj_vlnce_episode):
    # R2R-CE's own gt files list the episodes in another order than the episode file does
    episodes = [traj_vlnce_episode(episode_id=k)[0] for k in range(1, 30)]
    gt = {str(k): {"actions": [1] * k + [0], "locations": [[0.0, 0.0, -0.25 * j] for j in range(k + 1)]}
          for k in random.Random(1).sample(range(1, 30), 29)}
    split = tmp_path / "val" / "val.json.gz"
    split.parent.mkdir()
    write(split, json.dumps({"episodes": [{**e, "start_position": [0.0, 0.0, 0.0]} for e in episodes]}))
    write(tmp_path / "val" / "val_gt.json.gz", json.dumps(gt))
    read = list(read_episodes("r2r_ce", tmp_path / "val"))
    assert [e.episode_id for e in read] == [str(k) for k in range(1, 30)]
    assert all(len(e.actions) == int(e.episode_id) + 1 and len(e.locations) == int(e.episode_id) + 1 for e in read)
