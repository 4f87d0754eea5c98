"""The primitive actions of one episode are capped (inputs.max_episode_actions, default 20000, far above real
data: R2R-CE val_seen's longest trajectory is a few hundred): a ground-truth entry of a million turns (3 MB,
under the byte caps) ran unbounded; it is now refused in one line naming the file and the field, with little
memory. The cap changes no data that passes it, so it is not part of the recipe hash."""
import gzip
import json

import pytest

from dataforge.recipe import load_recipe, recipe_hash
from build_helpers import demo_cache, r2r_recipe, run_cli, run_cli_measured  # noqa: F401 - demo_cache: autouse
from hostile_helpers import refused

PEAK_RSS_MIB = 1000  # the refused build's whole process: ~300 MiB measured


@pytest.fixture
def gt_split(tmp_path, scene_demo, scene_demo_episodes):
    """``write(first_actions=None, overrides=None) -> recipe``: the demo split, its first ground-truth entry's
    actions replaced (its locations kept consistent: turns only); ``write.gt`` is the ground-truth file."""
    scenes_root, _ = scene_demo
    folder = tmp_path / "episodes" / "demo"
    folder.mkdir(parents=True)
    episodes, ground_truth = scene_demo_episodes
    first = str(episodes["episodes"][0]["episode_id"])

    def write(first_actions=None, overrides=None):
        gt = dict(ground_truth)
        if first_actions is not None:
            gt[first] = {"actions": first_actions, "locations": ground_truth[first]["locations"][:1]}
        (folder / "demo.json.gz").write_bytes(gzip.compress(json.dumps(episodes).encode()))
        write.gt.write_bytes(gzip.compress(json.dumps(gt).encode()))
        return r2r_recipe(tmp_path, folder.parent, scenes_root, {"inputs.limit": 1, **(overrides or {})})

    write.gt, write.first = folder / "demo_gt.json.gz", first
    return write


def test_a_million_turns_are_refused_in_one_line_with_little_memory(gt_split, tmp_path):
    recipe = gt_split([2] * 1_000_000 + [0])
    code, stderr, peak_rss_mib = run_cli_measured("-q", "build", recipe)
    refused((code, stderr.splitlines(), ""), f"{gt_split.gt}: [\"{gt_split.first}\"]",
            "actions: 1000001 primitive actions, over the 20000 one episode may hold (inputs.max_episode_actions)")
    assert peak_rss_mib < PEAK_RSS_MIB
    assert not (tmp_path / "out").exists()


def test_the_cap_is_overridable_and_not_part_of_the_recipe_hash(gt_split, capsys):
    recipe = gt_split()  # the demo's first episode: 77 primitive actions
    code, err, _ = run_cli(capsys, "-q", "build", gt_split(overrides={"inputs.max_episode_actions": 50}))
    refused((code, err, ""), "actions: 77 primitive actions, over the 50 one episode may hold")
    assert recipe_hash(load_recipe(recipe)) == recipe_hash(load_recipe(recipe, overrides={
        "inputs.max_episode_actions": 100}))
    assert run_cli(capsys, "-q", "build", gt_split(overrides={"inputs.max_episode_actions": 77}))[0] == 0
