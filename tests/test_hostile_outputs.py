"""Output folders: a stop at any moment leaves a folder the same command resumes (before, a SIGINT landing just
after meta/ was created left an empty meta/ that every rerun refused), and one rule for every command that
writes: a non-empty folder that no dataforge command made is refused, its files untouched (before, ``ablate``
wrote its variants among the user's files), and an ``ablate`` grid too large to build is refused before it is
expanded."""
import os
import subprocess
import sys

import pytest
import yaml

from build_helpers import demo_cache, run_cli, small_recipe  # noqa: F401 - demo_cache: the session's demo houses
from hostile_helpers import REPO, dataforge, refused

TINY = {"inputs.synthetic.episodes": 1, "camera.width": 32, "camera.height": 32, "panorama.face_size": 32,
        "history.frames": 2}

# The CLI with a stop sent at one exact moment: right after the folder ``meta`` is created (the process signals
# itself from inside the mkdir, so the stop lands there on every run, however fast the machine).
STOP_AFTER_META = """import os, pathlib, runpy, signal, sys
signum = getattr(signal, sys.argv.pop(1))
mkdir = pathlib.Path.mkdir
def mkdir_then_stop(self, *args, **kwargs):
    mkdir(self, *args, **kwargs)
    if self.name == "meta":
        pathlib.Path.mkdir = mkdir
        os.kill(os.getpid(), signum)
pathlib.Path.mkdir = mkdir_then_stop
runpy.run_module("dataforge.cli", run_name="__main__", alter_sys=True)
"""


def stopped_after_meta(signum: str, *argv) -> int:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-c", STOP_AFTER_META, signum, "-q", *map(str, argv)], env=env,
                          capture_output=True).returncode


@pytest.mark.parametrize("signum, code, rerun", [("SIGINT", 130, ()), ("SIGTERM", 143, ("--overwrite",))])
def test_a_stop_right_after_meta_is_created_leaves_a_folder_the_same_command_resumes(tmp_path, signum, code, rerun):
    recipe = small_recipe(tmp_path, TINY)
    out = tmp_path / "out"
    assert stopped_after_meta(signum, "build", recipe) == code
    assert (out / "meta").is_dir() and not (out / "meta" / "build.json").exists()  # the stop landed there
    result = dataforge("build", recipe, *rerun)
    assert result[0] == 0, result[1]
    assert (out / "meta" / "manifest.json").is_file()


def test_a_folder_with_only_a_stopped_builds_temporary_file_is_taken(tmp_path, capsys):
    recipe = small_recipe(tmp_path, TINY)
    (tmp_path / "out" / "meta").mkdir(parents=True)
    (tmp_path / "out" / "meta" / ".build.json.1234.tmp").write_text("{")
    (tmp_path / "out" / ".README.md.1234.tmp").write_text("#")
    assert run_cli(capsys, "-q", "build", recipe)[0] == 0
    assert not list((tmp_path / "out").rglob(".*.tmp"))
    assert run_cli(capsys, "validate", tmp_path / "out", "--no-images")[0] == 0


@pytest.mark.parametrize("user_file, rerun", [("data/photo.jpg", ()), ("meta/notes.txt", ("--overwrite",)),
                                              ("notes.txt", ("--overwrite",))])
def test_build_refuses_a_folder_of_the_users_files(tmp_path, capsys, user_file, rerun):
    """Also one whose only entries have the names a build writes (data/, meta/)."""
    recipe = small_recipe(tmp_path, TINY)
    (tmp_path / "out" / user_file).parent.mkdir(parents=True, exist_ok=True)
    (tmp_path / "out" / user_file).write_text("mine")
    code, err, _ = run_cli(capsys, "-q", "build", recipe, *rerun)
    refused((code, err, ""), f"{tmp_path / 'out'}: output.dir: exists, is not empty and holds no dataforge build "
                             "(no meta/build.json)")
    assert (tmp_path / "out" / user_file).read_text() == "mine"


@pytest.mark.parametrize("edit", [lambda r: r.update(episodes=3), lambda r: r.update(name="../../x"),
                                  lambda r: r["files"]["steps"].update(rows="114")],
                         ids=["episodes a number", "another shard's name", "rows a string"])
def test_a_resumed_build_redoes_a_shard_whose_record_was_edited(tmp_path, capsys, edit):
    import json

    recipe = small_recipe(tmp_path, TINY)
    assert run_cli(capsys, "-q", "build", recipe)[0] == 0
    record_file = tmp_path / "out" / "meta" / "shards" / "shard-00000.json"
    record = json.loads(record_file.read_text())
    edit(record)
    record_file.write_text(json.dumps(record))
    code, err, out = run_cli(capsys, "-q", "build", recipe)  # was TypeError, exit 1, or the record kept as it was
    assert code == 0 and "(0 already done)" in out, err
    assert run_cli(capsys, "-q", "validate", tmp_path / "out", "--no-images")[0] == 0


def study(tmp_path, grid: dict) -> tuple:
    """An ablation spec of the tiny demo recipe over ``grid``, into tmp_path/study: (spec path, its folder)."""
    base = small_recipe(tmp_path, TINY)
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({"base": base.name, "output": "study", "grid": grid}))
    return spec, tmp_path / "study"


def test_ablate_refuses_a_folder_of_the_users_files_as_build_does(tmp_path):
    spec, folder = study(tmp_path, {"depth.encoding": ["linear", "log"]})
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    for rerun in ((), ("--overwrite",)):
        refused(dataforge("ablate", spec, *rerun), f"{folder}: output: exists, is not empty and holds no dataforge "
                                                   "ablation study")
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]


def test_ablate_writes_into_its_own_folder_again(tmp_path, capsys):
    spec, folder = study(tmp_path, {"depth.encoding": ["log"]})
    assert run_cli(capsys, "-q", "ablate", spec)[0] == 0
    assert run_cli(capsys, "-q", "ablate", spec)[0] == 0  # a rerun resumes every variant
    assert {"log", "report.md"} <= {p.name for p in folder.iterdir()}


def test_ablate_takes_a_folder_its_stop_left_before_the_study_was_marked(tmp_path, capsys):
    spec, folder = study(tmp_path, {"depth.encoding": ["log"]})
    folder.mkdir()
    (folder / ".dataforge-ablation.json.4321.tmp").write_text("{")  # stopped while writing its marker
    assert run_cli(capsys, "-q", "ablate", spec)[0] == 0
    assert (folder / "log" / "meta" / "manifest.json").is_file() and not list(folder.glob(".*.tmp"))


def test_an_ablate_grid_too_large_is_refused_before_it_is_expanded(tmp_path):
    """8 keys x 10 values (10^8 variants) used to be expanded eagerly: 3 GB in 26 s."""
    grid = {f"depth.{key}": list(range(10)) for key in ("dmin", "dmax", "a", "b", "c", "d", "e", "f")}
    spec, folder = study(tmp_path, grid)
    line = refused(dataforge("ablate", spec), f"{spec}: grid: 100000000 variants (grid 10 x 10 x 10 x 10 x 10 x 10 "
                                              "x 10 x 10, plus 0 listed), over the 256")
    assert "MAX_VARIANTS" in line and not folder.exists()


def test_export_overwrite_replaces_only_an_earlier_export(eco_cubemap, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("mine")
    refused(dataforge("export", eco_cubemap, "--to", "navila", out, "--overwrite"),
            f"{out}: OUT: exists, is not empty and holds no dataforge export (no .dataforge-export.json)")
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]
    exported = tmp_path / "exported"
    assert dataforge("export", eco_cubemap, "--to", "navila", exported)[0] == 0
    assert dataforge("export", eco_cubemap, "--to", "navila", exported, "--overwrite")[0] == 0

