"""Every command and snippet of the README runs: its ``bash`` and ``python`` blocks are run in order on a small
build of the demo, so a README that drifts from the code fails here. A block that cannot run in a test says so
on the line before its fence (docs/development.md, "The README's blocks run")."""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
RUN_LANGUAGES = {"bash", "python"}
SHOWN_LANGUAGES = {"text", "yaml", ""}  # output, layouts, recipes and the module chain: shown, not run
COMMAND = re.compile(r"^\s*(\$ |\./dev|dataforge |python|pip |import |from \w+ import)", re.M)
NOT_RUN, NEEDS_R2R_CE, NEEDS_TORCH = "not run", "needs r2r_ce", "needs torch"
MARKER = re.compile(r"<!-- readme-test: (not run|needs r2r_ce|needs torch): (\S.*?) -->")
FENCE = re.compile(r"^```(\w*)\n(.*?)^```\n", re.S | re.M)


@dataclass(frozen=True)
class Block:
    line: int  # of the opening fence, 1-based
    language: str
    code: str
    marker: str | None  # NOT_RUN, NEEDS_R2R_CE, NEEDS_TORCH or None
    reason: str | None

    def __str__(self) -> str:
        return f"README.md:{self.line} ({self.language})"


def readme_blocks(text: str) -> list[Block]:
    blocks = []
    for fence in FENCE.finditer(text):
        before = text[:fence.start()].rstrip("\n").rsplit("\n", 1)[-1]
        marker = MARKER.fullmatch(before.strip())
        blocks.append(Block(text.count("\n", 0, fence.start()) + 1, fence.group(1), fence.group(2),
                            marker.group(1) if marker else None, marker.group(2) if marker else None))
    return blocks


BLOCKS = readme_blocks(README.read_text())
RUN_BLOCKS = [b for b in BLOCKS if b.language in RUN_LANGUAGES and b.marker != NOT_RUN]
# what the README says a block prints, by its first line (the demo's first episode has 55 merged steps)
PRINTS = {"dataforge build recipes/demo.yaml --limit 1 --out build/demo-small": [
    "built 55 samples from 1 episodes in 1 shards (0 already done)", "build/demo-small: ok"]}


def test_every_block_has_a_known_language_and_every_marker_a_block():
    assert [str(b) for b in BLOCKS if b.language not in RUN_LANGUAGES | SHOWN_LANGUAGES] == []
    assert [str(b) for b in BLOCKS if b.language == "" and COMMAND.search(b.code)] == []  # commands say bash
    text = README.read_text()
    markers = [m.start() for m in re.finditer(r"<!-- readme-test", text)]
    attached = [text.rindex("<!-- readme-test", 0, text.index(f"```{b.language}\n{b.code}"))
                for b in BLOCKS if b.marker]
    assert sorted(attached) == markers  # a marker that is misspelt or stands apart from a fence fails here


def test_only_the_marked_blocks_are_left_out_and_each_says_why():
    left_out = [b for b in BLOCKS if b.language in RUN_LANGUAGES and b not in RUN_BLOCKS]
    assert all(b.marker == NOT_RUN and b.reason for b in left_out)
    assert len(left_out) + len(RUN_BLOCKS) == sum(b.language in RUN_LANGUAGES for b in BLOCKS)
    # the blocks left out are exactly these: the quick start (CI runs it), and the user's own data
    assert [b.code.split()[0] for b in left_out] == ["./dev", "mkdir", "dataforge"]
    assert all(b.marker is None or b.language in RUN_LANGUAGES for b in BLOCKS)
    assert all(any(b.code.startswith(first_line) for b in RUN_BLOCKS) for first_line in PRINTS)


def commands(script: str) -> list[str]:
    """The command lines of a shell script or block: comments and blank lines dropped."""
    return [line.split("#", 1)[0].strip() for line in script.splitlines()
            if line.split("#", 1)[0].strip() and not line.lstrip().startswith("#")]


def test_ci_runs_exactly_the_quick_start():
    quick_start = next(b for b in BLOCKS if b.code.startswith("./dev"))
    ci = [line for line in commands((REPO / ".ci" / "run").read_text()) if line.startswith("./dev")]
    assert ci == commands(quick_start.code) == ["./dev demo", "./dev test"]


@pytest.fixture(scope="session")
def readme_folder(tmp_path_factory, eco_cache, request):
    """A folder laid out as a clone after ``./dev demo``: recipes/ and examples/ (links to the checkout's),
    build/demo (the demo recipe built with one episode), and where the R2R-CE val_seen split is on this
    machine, data/R2R_VLNCE_v1-3_preprocessed/val_seen linked to it. Returns the folder, its environment and
    the build's stdout."""
    folder = tmp_path_factory.mktemp("readme")
    for name in ("recipes", "examples"):
        (folder / name).symlink_to(REPO / name)
    env = {**os.environ, "DATAFORGE_CACHE": str(eco_cache),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    build = subprocess.run([sys.executable, "-m", "dataforge.cli", "build", "recipes/demo.yaml", "--limit", "1",
                            "--out", "build/demo"], cwd=folder, env=env, capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    try:
        r2r_ce = request.getfixturevalue("traj_r2r_ce_dir")
    except pytest.skip.Exception:
        r2r_ce = None
    if r2r_ce is not None:
        (folder / "data" / "R2R_VLNCE_v1-3_preprocessed").mkdir(parents=True)
        (folder / "data" / "R2R_VLNCE_v1-3_preprocessed" / "val_seen").symlink_to(r2r_ce / "val_seen")
    return folder, env, build.stdout, r2r_ce is not None


@pytest.mark.parametrize("block", RUN_BLOCKS, ids=str)
def test_the_readme_block_runs(block, readme_folder):
    folder, env, _, has_r2r_ce = readme_folder
    if block.marker == NEEDS_R2R_CE and not has_r2r_ce or block.marker == NEEDS_TORCH and not find_spec("torch"):
        pytest.skip(f"{block}: {block.reason}")
    argv = ["bash", "-euo", "pipefail", "-c", block.code] if block.language == "bash" else [sys.executable, "-c",
                                                                                             block.code]
    run = subprocess.run(argv, cwd=folder, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"{block} failed ({shlex.join(argv[:1])}):\n{run.stdout}\n{run.stderr}"
    first_line = block.code.splitlines()[0]
    for said in next((v for k, v in PRINTS.items() if first_line.startswith(k)), []):
        assert said in run.stdout


def shape_of(line: str) -> str:
    """A summary line with its numbers, hash and folder blanked: what stays the same from build to build."""
    line = re.sub(r"-> .*$", "-> <dir>", re.sub(r"\b[0-9a-f]{64}\b", "<hash>", line))
    return re.sub(r"\d+(\.\d+)?", "<n>", line)


def test_what_the_demo_prints_is_what_a_build_prints(readme_folder):
    _, _, printed, _ = readme_folder
    section = README.read_text().split("### What `./dev demo` prints when it works", 1)[1]
    shown = FENCE.search(section).group(2).splitlines()
    assert [shape_of(line) for line in shown] == [shape_of(line) for line in printed.splitlines()]
    # and the figures are the whole demo's: its episodes, every one a shard group of the one house
    demo = yaml.safe_load((REPO / "recipes" / "demo.yaml").read_text())
    assert f" from {demo['inputs']['synthetic']['episodes']} episodes " in shown[0]


def test_the_layout_the_readme_shows_is_what_a_build_writes(readme_folder):
    built = readme_folder[0] / "build" / "demo"
    section = README.read_text().split("## Layout of a built dataset", 1)[1]
    shown = re.findall(r"^<out>/(\S+)(.*)$", FENCE.search(section).group(2), re.M)
    with_frames_table = [path for path, what in shown if "output.frames_table" in what]
    assert with_frames_table == ["data/frames/shard-00000.parquet"]  # the demo builds no frames table
    assert [path for path, _ in shown if not (built / path).is_file()] == with_frames_table
    written = sorted(str(p.relative_to(built)) for p in built.rglob("*") if p.is_file())
    shown_kinds = {re.sub(r"\d{5}", "*", path) for path, _ in shown}
    assert [path for path in written if re.sub(r"\d{5}", "*", path) not in shown_kinds] == []


def test_the_columns_of_a_sample_are_those_the_readme_lists(readme_folder):
    import pyarrow.parquet as pq

    built = readme_folder[0] / "build" / "demo"
    table = README.read_text().split("a row of `data/steps` holds:\n\n", 1)[1].split("\n\n", 1)[0]
    rows = [line.split("|")[1:3] for line in table.splitlines()[2:]]
    # a row that says "with <setting>" or names inputs.extra_columns is there only when the recipe asks
    always = {name for names, what in rows if not what.strip().startswith("with ")
              and "inputs.extra_columns" not in what for name in re.findall(r"`(\w+)`", names)}
    assert always == set(pq.read_schema(next((built / "data" / "steps").glob("*.parquet"))).names)


def test_the_command_synopses_are_the_clis_commands_and_options(capsys):
    from dataforge.cli import main

    section = README.read_text().split("\n## Commands\n", 1)[1]
    synopses = [line.split("#")[0].split() for line in FENCE.search(section).group(2).splitlines()]
    assert {words[0] for words in synopses} == {"dataforge"}
    with pytest.raises(SystemExit):
        main(["--help"])
    commands = capsys.readouterr().out.split("\n  COMMAND\n", 1)[1].split("\n\n", 1)[0]
    listed = re.findall(r"^    (\w+) ", commands, re.M)
    assert sorted(words[1] for words in synopses) == sorted(listed)
    for words in synopses:
        with pytest.raises(SystemExit):
            main([words[1], "--help"])
        usage = capsys.readouterr().out
        assert [w for w in re.findall(r"--?[a-z][\w-]*", " ".join(words[2:])) if w not in usage] == []


def test_the_minimal_r2r_ce_recipe_reads_the_layout_the_readme_gives(traj_r2r_ce_dir, tmp_path):
    from dataforge.recipe import load_recipe
    from dataforge.trajectories import read_episodes

    section = README.read_text().split("## Your own R2R-CE data on Matterport3D", 1)[1].split("\n## ", 1)[0]
    recipe_text = next(b.code for b in readme_blocks(section) if b.language == "yaml")
    (tmp_path / "data" / "R2R_VLNCE_v1-3_preprocessed").mkdir(parents=True)
    (tmp_path / "data" / "R2R_VLNCE_v1-3_preprocessed" / "val_seen").symlink_to(traj_r2r_ce_dir / "val_seen")
    (tmp_path / "data" / "scene_datasets").mkdir()
    (tmp_path / "my_r2r.yaml").write_text(recipe_text)
    recipe = load_recipe(tmp_path / "my_r2r.yaml")
    assert (recipe.inputs.format, recipe.inputs.split) == ("r2r_ce", "val_seen")
    assert recipe.inputs.scenes_root == tmp_path / "data" / "scene_datasets"
    assert recipe.output.dir == tmp_path / "build" / "r2r_val_seen"
    episode = next(iter(read_episodes("r2r_ce", recipe.inputs.path, split="val_seen")))
    scan = re.fullmatch(r"mp3d/(\w+)/(\w+)\.glb", episode.scene_id)
    assert scan and scan.group(1) == scan.group(2)  # data/scene_datasets/mp3d/<scan>/<scan>.glb, as shown
    assert "data/scene_datasets/mp3d/<scan>/<scan>.glb" in section
