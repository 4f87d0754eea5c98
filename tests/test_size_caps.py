"""Size caps on episode input (inputs.max_instruction_chars, max_episode_bytes, max_episode_file_bytes): a huge
instruction, a huge episode or a gzip bomb is refused with one line naming the file and the field, exit 2,
while the process stays small (before the caps, a 10 MB instruction built to exit 0 at a 10 GB peak and a
100 MB one died of MemoryError)."""
import gzip
import json

import pytest

from dataforge.errors import InputError
from dataforge.recipe import SizeCaps
from dataforge.trajectories import read_jsonl, read_r2r_ce
from build_helpers import (MIB, demo_cache, gzip_with_filler, r2r_recipe, run_cli, run_cli_measured,  # noqa: F401
                           small_recipe, with_huge_instruction)

PEAK_RSS_MIB = 1000  # the refused build's whole process (numpy, open3d, pyarrow imported): ~250 MiB measured


@pytest.fixture
def split(tmp_path, scene_demo, scene_demo_episodes):
    """``split(episodes_file=None, gt_file=None, overrides=None) -> recipe``: the demo split with the given
    gzipped bytes as its episode file or ground truth, and a recipe reading it; ``split.files`` names them."""
    scenes_root, _ = scene_demo
    folder = tmp_path / "episodes" / "demo"
    folder.mkdir(parents=True)
    files = {"episodes": folder / "demo.json.gz", "gt": folder / "demo_gt.json.gz"}
    originals = [gzip.compress(json.dumps(content).encode()) for content in scene_demo_episodes]

    def write(episodes_file=None, gt_file=None, overrides=None):
        files["episodes"].write_bytes(episodes_file or originals[0])
        files["gt"].write_bytes(gt_file or originals[1])
        return r2r_recipe(tmp_path, folder.parent, scenes_root, {"inputs.limit": 1, **(overrides or {})})

    write.files = files
    return write


def refusal(code: int, stderr: str) -> str:
    """The one error line of a refused build (exit 2)."""
    lines = stderr.splitlines()
    assert code == 2 and len(lines) == 1, stderr
    return lines[0]


@pytest.mark.slow
@pytest.mark.parametrize("chars, field, setting", [
    (100_000_000, "episodes[0]: over 16000000 bytes of JSON", "inputs.max_episode_bytes"),
    (10_000_000, "episodes[0] (episode_id=1).instruction.instruction_text: 10000000 characters",
     "inputs.max_instruction_chars"),
    (4_000_000_000, "episodes[0]: over 16000000 bytes of JSON", "inputs.max_episode_bytes"),
], ids=["100 MB instruction", "10 MB instruction", "4 MB gzip of a 4 GB instruction"])
def test_a_huge_instruction_is_refused_in_one_line_with_little_memory(split, scene_demo_episodes, tmp_path, chars,
                                                                       field, setting):
    recipe = split(with_huge_instruction(scene_demo_episodes[0], chars))
    code, stderr, peak_rss_mib = run_cli_measured("-q", "build", recipe)
    line = refusal(code, stderr)
    assert line.startswith(f"dataforge: error: {split.files['episodes']}: {field}") and setting in line
    assert peak_rss_mib < PEAK_RSS_MIB
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_jsonl_line_that_inflates_to_gigabytes_is_refused_at_the_cap(scene_demo, tmp_path):
    scenes_root, _ = scene_demo
    episodes = tmp_path / "demo.jsonl.gz"
    episodes.write_bytes(gzip_with_filler(b'{"episode_id": 1, "instruction": "', b"go ", 4_000_000_000, b'"}\n'))
    inputs = {"format": "jsonl", "path": str(episodes), "scenes_root": str(scenes_root), "up_axis": "y"}
    code, stderr, peak_rss_mib = run_cli_measured("-q", "build", small_recipe(tmp_path, {"inputs": inputs}))
    line = refusal(code, stderr)
    assert line.startswith(f"dataforge: error: {episodes}: line 1: over 16000000 bytes")
    assert peak_rss_mib < PEAK_RSS_MIB


@pytest.mark.parametrize("setting, value, which, message", [
    ("max_instruction_chars", 20, "episodes",
     ": episodes[0] (episode_id=1).instruction.instruction_text: 194 characters, over the cap of 20"),
    ("max_episode_bytes", "1kB", "gt", ': ["1"]: over 1000 bytes of JSON'),  # the first read: a 2 kB entry
    ("max_episode_file_bytes", "2kB", "gt", ": inflates to over 2000 bytes"),
], ids=["instruction", "episode", "file"])
def test_each_cap_is_a_recipe_setting(split, capsys, setting, value, which, message):
    code, errors, _ = run_cli(capsys, "-q", "build", split(overrides={f"inputs.{setting}": value}))
    assert code == 2 and len(errors) == 1
    assert errors[0].startswith(f"dataforge: error: {split.files[which]}{message}") and f"inputs.{setting}" in errors[0]


def test_a_cap_raised_in_the_call_reads_what_the_default_refuses(split, scene_demo_episodes, tmp_path):
    split(with_huge_instruction(scene_demo_episodes[0], 60_000))
    path = split.files["episodes"]
    with pytest.raises(InputError) as refused:
        next(iter(read_r2r_ce(path)))
    assert (refused.value.file, refused.value.field) == (str(path),
                                                         "episodes[0] (episode_id=1).instruction.instruction_text")
    assert refused.value.message == ("60000 characters, over the cap of 50000 on one instruction "
                                     "(inputs.max_instruction_chars); raise it to read this episode")
    assert len(next(iter(read_r2r_ce(path, size_caps=SizeCaps(instruction_chars=60_000)))).instruction) == 60_000


def test_a_whitespace_bomb_is_stopped_at_the_file_cap(tmp_path):
    bomb = tmp_path / "demo.jsonl.gz"
    bomb.write_bytes(gzip_with_filler(b"", b"\n", 64 * MIB, b""))
    with pytest.raises(InputError) as refused:
        list(read_jsonl(bomb, size_caps=SizeCaps(file_bytes=1_000_000)))
    assert (refused.value.file, refused.value.field, refused.value.message) == (
        str(bomb), "", "inflates to over 1000000 bytes, the cap on one episode file (inputs.max_episode_file_bytes); "
                       "raise it to read this file")
