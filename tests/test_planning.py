"""Planning streams: memory flat in the number of episodes, the same shards every time, resumable by shard, and
progress shown from the start."""
import dataclasses
import gzip
import io
import json
import pickle
import re
import tracemalloc
from contextlib import contextmanager
from pathlib import Path

import pytest

from build_helpers import demo_cache, r2r_recipe, small_recipe  # noqa: F401
from dataforge import planning
from dataforge.inputs import read_inputs, readable_episodes, resolve_inputs
from dataforge.planning import StoredEpisodes, cut_shards, estimated_step_bytes, plan_build
from dataforge.progress import progress_bar
from dataforge.recipe import load_recipe
from dataforge.samples import episode_steps
from dataforge.steps import step_count
from dataforge.trajectories import jsonstream

SCENES = ("demo/b/b.glb", "demo/a/a.glb")


def write_r2r_split(folder: Path, count: int, scene_ids=SCENES, scene_files=SCENES) -> tuple[Path, Path]:
    """An R2R-CE split "demo" of ``count`` short episodes (two forwards, a left turn, stop) cycling through
    ``scene_ids`` (episode n has scene_ids[n % len]), the ``scene_files`` empty files under the scenes root
    (planning opens no mesh), its ground truth in reverse order as R2R-CE's is not in episode order:
    (episodes dir, scenes root)."""
    scenes_root = folder / "scenes"
    for scene in scene_files:
        (scenes_root / scene).parent.mkdir(parents=True, exist_ok=True)
        (scenes_root / scene).touch()
    split = folder / "episodes" / "demo"
    split.mkdir(parents=True)
    with gzip.open(split / "demo.json.gz", "wt") as out:
        out.write('{"episodes": [' + ", ".join(json.dumps({
            "episode_id": n, "trajectory_id": n, "scene_id": scene_ids[n % len(scene_ids)],
            "start_position": [n * 0.001, 0.0, 0.0], "start_rotation": [0.0, 0.0, 0.0, 1.0], "goals": [{"position": [n * 0.001, 0.0, -0.5], "radius": 3.0}],
            "instruction": {"instruction_text": f"walk ahead and turn left ({n})"}}) for n in range(1, count + 1))
                  + "]}")
    with gzip.open(split / "demo_gt.json.gz", "wt") as out:
        out.write("{" + ", ".join(f'"{n}": ' + json.dumps({
            "actions": [1, 1, 2, 0], "locations": [[n * 0.001, 0.0, -0.25 * k] for k in range(3)]})
            for n in range(count, 0, -1)) + "}")
    return folder / "episodes", scenes_root


def recipe_of(folder: Path, count: int, overrides: dict | None = None):
    episodes_dir, scenes_root = write_r2r_split(folder, count)
    return load_recipe(r2r_recipe(folder, episodes_dir, scenes_root, {"output.shard_bytes": "1GB",
                                                                      **(overrides or {})}))


def planning_peak_bytes(recipe) -> int:
    """The peak of Python's allocations while ``recipe`` is planned."""
    tracemalloc.start()
    try:
        plan = plan_build(recipe)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    plan.close()
    return peak


@pytest.mark.slow
def test_planning_memory_does_not_grow_with_the_number_of_episodes(tmp_path, monkeypatch):
    monkeypatch.setattr(jsonstream, "CHUNK_CHARS", 1 << 16)  # both files span many chunks at either size
    plan_build(recipe_of(tmp_path / "warm-up", 10)).close()  # modules imported on the first plan
    small = planning_peak_bytes(recipe_of(tmp_path / "small", 600))
    large = planning_peak_bytes(recipe_of(tmp_path / "large", 1_800))
    # held in memory, as they were, the 1,200 more episodes would take 2.1 MB (1.75 KB each)
    assert large - small < 1_000_000, (small, large)


def test_shards_group_episodes_by_scene_then_split_in_file_order_cut_by_the_budget():
    rows = [(0, "a", 1, 4), (0, "a", 3, 4), (0, "a", 5, 4), (1, "a", 7, 2), (0, "b", 2, 9)]  # already sorted
    assert list(cut_shards(rows, budget_bytes=80, step_bytes=10)) == [
        (0, "a", 1, 3, 2, 8),  # a third episode of 4 steps would pass the 8 steps the budget holds
        (0, "a", 5, 5, 1, 4),
        (1, "a", 7, 7, 1, 2),  # another split: another shard
        (0, "b", 2, 2, 1, 9),  # larger than the budget: a shard of its own
    ]


def test_a_plan_is_the_same_every_time_and_its_shards_read_their_episodes_back(tmp_path):
    recipe = recipe_of(tmp_path, 40)
    recipe = dataclasses.replace(recipe, output=dataclasses.replace(  # 3 episodes of 3 steps a shard
        recipe.output, shard_bytes=10 * estimated_step_bytes(recipe)))
    with plan_build(recipe) as first, plan_build(recipe) as again:
        def content(plan):
            return [(s.name, s.split, s.scene_id, s.num_steps, s.episode_ids) for s in plan.shards]

        assert content(first) == content(again)
        assert [s.scene_id for s in first.shards] == sorted(s.scene_id for s in first.shards)
        assert [len(s.episodes) for s in first.shards] == [3] * 6 + [2] + [3] * 6 + [2]
        episodes = [e for s in first.shards for e in s.episodes]
        assert sorted(int(e.episode_id) for e in episodes) == list(range(1, 41))
        for shard in first.shards:
            ids = [int(i) for i in shard.episode_ids]
            assert ids == sorted(ids) and {SCENES[i % 2] for i in ids} == {shard.scene_id}  # in file order
            assert shard.num_steps == sum(len(episode_steps(e, recipe)) for e in shard.episodes)


def test_one_scene_spelt_three_ways_is_one_shard_group_with_one_canonical_scene_id(tmp_path):
    hm3d = "hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"
    spellings = (f"data/scene_datasets/{hm3d}", "00800-TEEsavR23oF", "TEEsavR23oF", "./" + hm3d)
    episodes_dir, scenes_root = write_r2r_split(tmp_path, 8, scene_ids=spellings, scene_files=(hm3d,))
    recipe = load_recipe(r2r_recipe(tmp_path, episodes_dir, scenes_root, {"output.shard_bytes": "1GB"}))
    with plan_build(recipe) as plan:
        (shard,) = plan.shards
        assert shard.scene_id == hm3d and shard.scene_path == scenes_root / hm3d
        assert shard.episode_ids == [str(n) for n in range(1, 9)]   # one group, in file order
        assert {episode.scene_id for episode in shard.episodes} == {hm3d}
        assert not any("scene_id_as_written" in episode.extra for episode in shard.episodes)
    # the spelling of the file, when asked for as a column
    with plan_build(recipe.with_overrides(overrides={"inputs.extra_columns": ["scene_id_as_written"]})) as plan:
        (shard,) = plan.shards
        assert [episode.extra["scene_id_as_written"] for episode in shard.episodes] == \
            [spellings[n % len(spellings)] for n in range(1, 9)]


def test_a_shard_plan_ships_as_its_own_episodes_not_the_store(tmp_path):
    recipe = recipe_of(tmp_path, 10)
    with plan_build(recipe) as plan:
        shard = plan.shards[0]
        assert isinstance(shard.episodes, StoredEpisodes)
        ids = shard.episode_ids
        shipped = pickle.loads(pickle.dumps(shard))
    assert isinstance(shipped.episodes, list)   # readable after the plan's store is gone
    assert [str(e.episode_id) for e in shipped.episodes] == ids == ["1", "3", "5", "7", "9"]  # scene a sorts first
    assert shipped.episodes[0].actions == (1, 1, 2, 0)


@pytest.mark.parametrize("max_merge, rows", [(1, "merged"), (3, "merged"), (3, "primitive")])
def test_the_step_count_is_the_number_of_step_samples(tmp_path, max_merge, rows):
    recipe = load_recipe(small_recipe(tmp_path, {"actions.max_merge": max_merge, "step_rows": rows}))
    episodes = list(read_inputs(recipe, resolve_inputs(recipe)))
    assert [step_count(e, recipe.actions, rows) for e in episodes] == [len(episode_steps(e, recipe))
                                                                      for e in episodes]


class Terminal(io.StringIO):
    """stderr as a terminal of 120 columns, so that tqdm draws into it."""

    def isatty(self) -> bool:
        return True


def test_planning_shows_its_progress_from_before_the_first_episode(tmp_path, monkeypatch):
    recipe = recipe_of(tmp_path, 3_000)
    terminal = Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    monkeypatch.setenv("COLUMNS", "160")
    monkeypatch.setattr(jsonstream, "CHUNK_CHARS", 1 << 14)  # the episode file is read in many chunks
    bars, reports = {}, []  # the bars planning opens by name; (bytes read, file bytes, read bar's text) per report

    @contextmanager
    def recorded_bar(desc, *args, **kwargs):
        with progress_bar(desc, *args, **kwargs) as bar:
            bars[desc] = bar
            yield bar

    def reporting_reader(*args, on_read, **kwargs):
        def report(path, bytes_read, file_bytes):  # the reader's own report, then what the bar says after it
            on_read(path, bytes_read, file_bytes)
            reports.append((bytes_read, file_bytes, str(bars["plan: read"])))
        return readable_episodes(*args, on_read=report, **kwargs)

    monkeypatch.setattr(planning, "progress_bar", recorded_bar)
    monkeypatch.setattr(planning, "readable_episodes", reporting_reader)
    plan_build(recipe, progress=True).close()
    shown = terminal.getvalue()
    # the bar of episodes read is up before the ground truth is indexed, which comes before any episode
    assert shown.index("plan: read: 0episode") < shown.index("plan: ground truth") < shown.index("3000episode")
    # after each report of the reader, the bar tells how far into the episode file it is, and from the
    # second report on (a speed needs two), the time left to read it
    episode_file = tmp_path / "episodes" / "demo" / "demo.json.gz"
    assert len(reports) > 10 and reports[-1][:2] == (episode_file.stat().st_size,) * 2
    for n, (bytes_read, file_bytes, text) in enumerate(reports):
        share = f"demo.json.gz {round(100 * bytes_read / file_bytes)}% read"
        assert share in text and (n == 0 or re.search(re.escape(share) + r", \d\d:\d\d left", text))
    assert "plan: shards: 100%" in shown and "shards=2" in shown


def test_no_progress_is_drawn_when_not_asked_for(tmp_path, monkeypatch):
    terminal = Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    plan_build(recipe_of(tmp_path, 5)).close()
    assert terminal.getvalue() == ""


def test_a_build_on_a_terminal_says_it_is_starting_before_anything_else(tmp_path, monkeypatch):
    from dataforge.cli import main

    terminal = Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    assert main(["build", str(tmp_path / "missing.yaml")]) == 2
    assert terminal.getvalue().startswith("dataforge: starting\r")
    assert "missing.yaml" in terminal.getvalue()
