"""Resume after a crash and determinism: a build killed at any moment and run again ends with the dataset an
uninterrupted build writes (same content hash), readers never see a partial file, and the worker count does
not change a byte."""
import importlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from dataforge import __version__, cli
from dataforge.builder import build
from dataforge.planning import plan_build
from dataforge.recipe import load_recipe
from dataforge.validate import validate
from build_helpers import demo_cache, run_cli, small_recipe  # noqa: F401 - demo_cache is an autouse fixture

EPISODES = 4


@pytest.fixture(scope="module")
def reference(tmp_path_factory, eco_cache):
    """The small demo recipe (4 episodes, 1 MB shards) and its uninterrupted one-worker build:
    (recipe path, output folder, summary)."""
    folder = tmp_path_factory.mktemp("reference")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DATAFORGE_CACHE", str(eco_cache))
        recipe = small_recipe(folder, {"inputs.limit": EPISODES})
        summary = build(recipe, workers=1, progress=False)
    assert summary.shards >= 3
    return recipe, folder / "out", summary


def start_build(recipe: Path, out: Path, workers: int, log: Path) -> subprocess.Popen:
    """``dataforge build`` in a subprocess, as a user would run it."""
    with log.open("w") as stderr:
        return subprocess.Popen([sys.executable, "-m", "dataforge.cli", "-q", "build", str(recipe), "--out",
                                 str(out), "--workers", str(workers)], stdout=subprocess.DEVNULL, stderr=stderr)


def process_state(pid: int) -> tuple[str, int] | None:
    """(state letter, parent pid) of a process from /proc; None when it is gone."""
    try:
        state, ppid = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[:2]
    except (OSError, ValueError):
        return None
    return state, int(ppid)


def running(pid: int) -> bool:
    state = process_state(pid)
    return state is not None and state[0] != "Z"


def children(pid: int) -> list[int]:
    """Pids of the running processes whose parent is ``pid``."""
    states = {int(path.name): process_state(int(path.name)) for path in Path("/proc").iterdir()
              if path.name.isdigit()}
    return [child for child, state in states.items() if state and state[0] != "Z" and state[1] == pid]


def hidden_parquet(out: Path) -> list[Path]:
    return list((out / "data").glob("*/.shard-*.parquet.*.tmp"))


def readers_see_only_whole_files(out: Path) -> None:
    """pyarrow.dataset lists no hidden file, and every file it lists is whole (its footer is there)."""
    steps = out / "data" / "steps"
    files = ds.dataset(steps).files if steps.is_dir() else []
    assert not any(Path(f).name.startswith(".") for f in files)
    for f in files:
        assert pq.read_metadata(f).num_rows > 0


KILL_POINTS = {
    # name: (workers, condition on the output folder that triggers the SIGKILL)
    "before_any_shard": (1, lambda out: (out / "meta" / "build.json").exists()),
    "mid_shard": (1, lambda out: bool(hidden_parquet(out))),
    "after_first_record": (1, lambda out: (out / "meta" / "shards" / "shard-00000.json").exists()),
    "two_workers_mid_build": (2, lambda out: any((out / "meta" / "shards").glob("shard-*.json"))
                              and bool(hidden_parquet(out))),
}


@pytest.mark.slow
@pytest.mark.parametrize("point", KILL_POINTS)
def test_a_build_killed_with_sigkill_resumes_to_the_uninterrupted_dataset(reference, tmp_path, point):
    recipe, _, uninterrupted = reference
    workers, condition = KILL_POINTS[point]
    out = tmp_path / "out"
    process = start_build(recipe, out, workers, tmp_path / "stderr.txt")
    deadline = time.monotonic() + 60
    while not condition(out):
        assert process.poll() is None, f"the build ended before {point}: {(tmp_path / 'stderr.txt').read_text()}"
        assert time.monotonic() < deadline
        time.sleep(0.005)
    readers_see_only_whole_files(out)
    workers_pids = children(process.pid)
    process.send_signal(signal.SIGKILL)
    assert process.wait() == -signal.SIGKILL
    assert not (out / "meta" / "manifest.json").exists()
    assert len(workers_pids) == (workers if workers > 1 else 0)  # one worker runs in the build process
    deadline = time.monotonic() + 2
    while any(running(pid) for pid in workers_pids) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [pid for pid in workers_pids if running(pid)] == []  # no orphan goes on writing

    records_left = len(list((out / "meta" / "shards").glob("shard-*.json"))) if (out / "meta").exists() else 0
    resumed = build(recipe, out=out, workers=workers, progress=False)
    assert resumed.content_hash == uninterrupted.content_hash
    assert resumed.shards_skipped_done == records_left
    assert hidden_parquet(out) == [] and validate(out, progress=False) == []


# Runs ``dataforge build`` (cli.main) in a process that signals itself at an exact phase of the build:
# while the build's modules import trimesh, after planning has read its first episode, or after the first
# episode of the second shard is written (the shard then half done). At exit it prints what it saw.
SIGNALLING_BUILD = """
import atexit, os, signal, sys
phase, sent = sys.argv[1], getattr(signal, sys.argv[2])

def send():
    os.kill(os.getpid(), sent)

if phase == "imports":
    class SignalWhileImporting:  # asked for trimesh's spec by the import system: inside the import
        def find_spec(self, name, path=None, target=None):
            if name == "trimesh":
                sys.meta_path.remove(self)
                send()
    sys.meta_path.insert(0, SignalWhileImporting())
    atexit.register(lambda: print("trimesh whole:", hasattr(sys.modules.get("trimesh"), "load")))
elif phase == "planning":
    from dataforge import planning
    read = planning._ReadProgress.read
    def read_then_signal(progress):
        read(progress)
        planning._ReadProgress.read = read
        send()
    planning._ReadProgress.read = read_then_signal
elif phase == "shard":
    from dataforge.executors import local
    run_shard = local.run_shard
    def run_shard_signalling(variants, plan, on_episode=None):
        def episode_done(samples):
            on_episode(samples)
            send()
        return run_shard(variants, plan, on_episode=episode_done if plan.index == 1 else on_episode)
    local.run_shard = run_shard_signalling

from dataforge import cli
sys.exit(cli.main(sys.argv[3:]))
"""

SIGNAL_POINTS = {"sigint_during_imports": ("imports", signal.SIGINT),
                 "sigint_while_planning": ("planning", signal.SIGINT),
                 "sigint_mid_shard": ("shard", signal.SIGINT),
                 "sigterm_mid_shard": ("shard", signal.SIGTERM)}
STOPPED = {signal.SIGINT: (130, "dataforge: interrupted"), signal.SIGTERM: (143, "dataforge: terminated")}


@pytest.mark.slow
@pytest.mark.parametrize("point", SIGNAL_POINTS)
def test_a_signal_stops_the_build_with_one_line_and_it_resumes(reference, tmp_path, point):
    recipe, _, uninterrupted = reference
    phase, sent = SIGNAL_POINTS[point]
    out, temporary = tmp_path / "out", tmp_path / "tmp"
    temporary.mkdir()
    run = subprocess.run([sys.executable, "-c", SIGNALLING_BUILD, phase, sent.name, "-q", "build", str(recipe),
                          "--out", str(out), "--workers", "1"], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "TMPDIR": str(temporary)})
    assert (run.returncode, run.stderr.splitlines()) == (STOPPED[sent][0], [STOPPED[sent][1]])
    assert list(temporary.iterdir()) == []  # the plan store and any ground-truth index are gone
    if phase == "imports":  # the stop waited for the import it landed in, and came before any work
        assert run.stdout.splitlines() == ["trimesh whole: True"]
        assert not out.exists()
    elif phase == "planning":  # nothing is written before every episode is planned
        assert not out.exists()
    else:  # the first shard is done, the second was half written: only its temporary files are gone
        assert sorted(p.name for p in (out / "meta" / "shards").iterdir()) == ["shard-00000.json"]
        assert hidden_parquet(out) == [] and not (out / "meta" / "manifest.json").exists()
        resumed = build(recipe, out=out, progress=False)
        assert (resumed.shards_skipped_done, resumed.content_hash) == (1, uninterrupted.content_hash)


SWALLOWING_MODULE = """
import os, signal, time
try:  # as trimesh guards its optional imports: an exception raised in here would be kept, not raised
    os.kill(os.getpid(), signal.{name})
    busy_until = time.monotonic() + 0.3
    while time.monotonic() < busy_until:
        pass
    whole = True
except BaseException:
    whole = False
"""


@pytest.mark.parametrize("name, handler, stop", [
    ("SIGINT", lambda: cli._interrupt, KeyboardInterrupt),
    ("SIGTERM", lambda: cli._terminate_handler(os.getpid()), cli.Terminated)], ids=["sigint", "sigterm"])
def test_a_signal_inside_an_import_is_raised_once_the_import_has_ended(tmp_path, monkeypatch, name, handler, stop):
    (tmp_path / f"swallowing_{name}.py").write_text(SWALLOWING_MODULE.format(name=name))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cli, "_INTERRUPTS", [])
    previous = signal.signal(getattr(signal, name), handler())
    try:
        with pytest.raises(stop):
            importlib.import_module(f"swallowing_{name}")
            time.sleep(5)  # the held signal wakes this sleep
        assert sys.modules[f"swallowing_{name}"].whole
        assert cli._INTERRUPTS == ([signal.SIGINT] if name == "SIGINT" else [])
    finally:
        signal.signal(getattr(signal, name), previous)
        sys.modules.pop(f"swallowing_{name}", None)


def copy_of(reference, tmp_path) -> tuple[Path, Path]:
    recipe, out, _ = reference
    shutil.copytree(out, tmp_path / "out")
    return recipe, tmp_path / "out"


def test_a_kill_between_the_two_renames_of_a_shard_redoes_that_shard(reference, tmp_path):
    recipe, out = copy_of(reference, tmp_path)
    # the reasoning file is renamed into place first; the kill came before the steps file and the record
    steps = out / "data" / "steps" / "shard-00001.parquet"
    steps.rename(steps.with_name(".shard-00001.parquet.4242-0badc0de.tmp"))
    (out / "meta" / "shards" / "shard-00001.json").unlink()
    for name in ("manifest.json", "info.json"):
        (out / "meta" / name).unlink()
    resumed = build(recipe, out=out, progress=False)
    assert resumed.shards_skipped_done == resumed.shards - 1
    assert resumed.content_hash == reference[2].content_hash and validate(out, progress=False) == []


def test_a_kill_between_the_last_record_and_the_manifest_only_writes_the_metadata(reference, tmp_path):
    recipe, out = copy_of(reference, tmp_path)
    for name in ("meta/manifest.json", "meta/info.json", "README.md"):
        (out / name).unlink()
    (out / "meta" / ".manifest.json.tmp").write_text('{"half": ')
    resumed = build(recipe, out=out, progress=False)
    assert resumed.shards_skipped_done == resumed.shards
    assert resumed.content_hash == reference[2].content_hash and validate(out, progress=False) == []


def test_a_shard_whose_record_does_not_match_its_files_or_its_episodes_is_redone(reference, tmp_path):
    recipe, out = copy_of(reference, tmp_path)
    shard = out / "data" / "reasoning" / "shard-00002.parquet"
    shard.write_bytes(shard.read_bytes()[:100])
    (out / "meta" / "shards" / "shard-00000.json").write_text("{not json")
    record = out / "meta" / "shards" / "shard-00001.json"
    record.write_text(record.read_text().replace('"sources": [\n    "2"', '"sources": [\n    "99"'))
    assert '"99"' in record.read_text()  # as if the episode file had changed since
    resumed = build(recipe, out=out, progress=False)
    assert resumed.shards_skipped_done == resumed.shards - 3
    assert resumed.content_hash == reference[2].content_hash and validate(out, progress=False) == []


def test_a_finished_shard_with_one_byte_flipped_is_redone_on_resume(reference, tmp_path, capsys):
    recipe, out = copy_of(reference, tmp_path)
    shard = out / "data" / "steps" / "shard-00001.parquet"
    content = bytearray(shard.read_bytes())
    content[len(content) // 2] ^= 0xFF  # same size: only the record's sha256 tells
    shard.write_bytes(bytes(content))
    (out / "meta" / "manifest.json").unlink()
    code, _, _ = run_cli(capsys, "-q", "build", recipe, "--out", out)
    assert code == 0 and validate(out, progress=False) == []
    resumed = build(recipe, out=out, progress=False)  # the folder is whole again: everything is kept
    assert resumed.shards_skipped_done == resumed.shards
    assert resumed.content_hash == reference[2].content_hash


def test_a_record_whose_path_leaves_the_dataset_folder_is_not_done(reference, tmp_path):
    recipe, out = copy_of(reference, tmp_path)
    relative = "data/steps/shard-00001.parquet"
    escape = tmp_path / "outside.parquet"
    shutil.copy(out / relative, escape)  # the recorded size and sha256 match: only the path is wrong
    (out / relative).unlink()
    record = out / "meta" / "shards" / "shard-00001.json"
    record.write_text(record.read_text().replace(f'"{relative}"', '"../outside.parquet"'))
    (out / "meta" / "manifest.json").unlink()
    resumed = build(recipe, out=out, progress=False)
    assert resumed.shards_skipped_done == resumed.shards - 1
    assert resumed.content_hash == reference[2].content_hash and validate(out, progress=False) == []
    assert "outside" not in (out / "meta" / "manifest.json").read_text()


def test_a_resume_never_writes_through_a_symlink_out_of_the_dataset_folder(reference, tmp_path, capsys):
    recipe, out = copy_of(reference, tmp_path)
    outside = tmp_path / "elsewhere"
    shutil.move(out / "data" / "steps", outside)
    (out / "data" / "steps").symlink_to(outside, target_is_directory=True)
    (out / "meta" / "shards" / "shard-00001.json").unlink()  # a shard to redo, its file named as one outside
    before = {p.name: p.read_bytes() for p in outside.iterdir()}
    code, err, _ = run_cli(capsys, "-q", "build", recipe, "--out", out)
    assert code == 2 and len(err) == 1
    assert err[0].startswith(f"dataforge: error: {out / 'data' / 'steps'}: output.dir: leads outside the dataset")
    assert {p.name: p.read_bytes() for p in outside.iterdir()} == before


def test_an_unfinished_build_of_another_recipe_is_refused_unless_overwrite(reference, tmp_path, capsys):
    recipe, out = copy_of(reference, tmp_path)
    (out / "meta" / "manifest.json").unlink()
    other = small_recipe(tmp_path, {"inputs.limit": EPISODES, "images.quality": 80})
    code, err, _ = run_cli(capsys, "-q", "build", other, "--out", out)
    assert code == 2 and len(err) == 1 and "holds an unfinished build of another recipe" in err[0]
    assert run_cli(capsys, "-q", "build", other, "--out", out, "--overwrite")[0] == 0
    assert validate(out, progress=False) == []


def test_the_worker_count_changes_no_byte_and_no_row_order(reference, tmp_path):
    recipe, one_worker, uninterrupted = reference
    two_workers = build(recipe, out=tmp_path / "out", workers=2, progress=False)
    assert two_workers.content_hash == uninterrupted.content_hash
    for table in ("steps", "reasoning"):
        for shard in sorted((one_worker / "data" / table).glob("*.parquet")):
            ids = [pq.read_table(folder / "data" / table / shard.name, columns=["sample_id"]).column(0).to_pylist()
                   for folder in (one_worker, tmp_path / "out")]
            assert ids[0] == ids[1] and len(ids[0]) > 0


def test_a_generation_of_the_demo_house_cut_short_is_cleaned_up(tmp_path, monkeypatch):
    monkeypatch.setenv("DATAFORGE_CACHE", str(tmp_path / "cache"))
    recipe = load_recipe(small_recipe(tmp_path, {"inputs.synthetic.episodes": 2, "inputs.synthetic.seed": 5}))
    name = f"seed5-episodes2-yup-v{__version__}"
    finished = subprocess.Popen(["true"])
    finished.wait()
    dead = tmp_path / "cache" / "synthetic" / f".{name}.{finished.pid}.tmp"
    alive = tmp_path / "cache" / "synthetic" / f".{name}.{os.getppid()}.tmp"  # a generation still running
    for temp in (dead, alive):
        (temp / "scenes").mkdir(parents=True)
    assert sum(len(p.episodes) for p in plan_build(recipe).shards) == 2
    assert not dead.exists() and alive.exists()
    assert (tmp_path / "cache" / "synthetic" / name / "scenes").is_dir()
