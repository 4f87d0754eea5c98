"""The Ray executor: the same shards as the local executor, errors as one line, and Ray optional."""
import importlib.util
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from dataforge.builder import build
from dataforge.cli import main
from dataforge.errors import InputError

DEMO_RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml"
needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed")


@pytest.fixture
def small_demo(tmp_path, monkeypatch):
    """``make(**sections) -> recipe path``: recipes/demo.yaml at 64 px with 1 MB shards (one shard per demo
    episode), the demo bundle cached under tmp_path."""
    monkeypatch.setenv("DATAFORGE_CACHE", str(tmp_path / "cache"))

    def make(name="small", **sections):
        recipe = yaml.safe_load(DEMO_RECIPE.read_text())
        recipe["inputs"]["synthetic"]["episodes"] = 4
        recipe["panorama"]["face_size"] = 64
        recipe["camera"].update(width=64, height=64)
        recipe["output"]["shard_bytes"] = "1MB"
        recipe["progress"] = False
        for section, values in sections.items():
            recipe[section].update(values)
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(recipe))
        return path

    return make


@needs_ray
@pytest.mark.slow
def test_ray_build_writes_the_same_shards_as_the_local_executor(small_demo, tmp_path, monkeypatch):
    import ray

    from dataforge.executors import ray_cluster

    # one task submitted at a time: each next shard is submitted as one finishes
    monkeypatch.setattr(ray_cluster, "MIN_IN_FLIGHT", 1)
    monkeypatch.setattr(ray_cluster, "IN_FLIGHT_PER_CPU", 0)
    recipe = small_demo()
    local = build(recipe, out=tmp_path / "local", limit=3, workers=1, progress=False)
    on_ray = build(recipe, out=tmp_path / "ray", limit=3, workers=2, executor="ray", progress=False)

    assert local.shards >= 2
    assert on_ray.content_hash == local.content_hash
    assert (on_ray.samples, on_ray.episodes, on_ray.shards) == (local.samples, local.episodes, local.shards)
    steps = sorted(p.name for p in (tmp_path / "ray" / "data" / "steps").iterdir())
    assert steps == [f"shard-{i:05d}.parquet" for i in range(local.shards)]   # no temp file left behind
    assert not ray.is_initialized()   # the local Ray started for the build is shut down


@needs_ray
@pytest.mark.slow
def test_an_input_error_inside_a_ray_task_comes_back_as_one_line(small_demo, tmp_path, capsys):
    recipe = small_demo(renderer={"settings": {"rays_per_pixel": 4}})
    code = main(["build", str(recipe), "--executor", "ray", "--limit", "1", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.count("\n") == 0 and "renderer.settings.rays_per_pixel" in err and "no setting" in err


def test_without_ray_the_error_says_how_to_install_it(small_demo, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)   # makes `import ray` raise ImportError
    recipe = small_demo()
    with pytest.raises(InputError, match=r"pip install 'vln-dataforge\[ray\]'") as caught:
        build(recipe, out=tmp_path / "a", limit=1, executor="ray", progress=False)
    assert caught.value.field == "executor"

    code = main(["build", str(recipe), "--executor", "ray", "--limit", "1", "--out", str(tmp_path / "b")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "pip install 'vln-dataforge[ray]'" in err


@needs_ray
@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the Ray worker through /proc")
def test_a_shard_whose_worker_is_killed_is_rerun_and_the_dataset_is_unchanged(small_demo, tmp_path):
    """Ray reruns the task of a worker killed mid-shard (SIGKILL: nothing in it can clean up); the rerun
    writes the same files and the dead attempt's temporary files are removed."""
    import ray
    from dataforge.executors.ray_cluster import connect

    recipe = small_demo()
    local = build(recipe, out=tmp_path / "local", limit=3, workers=1, progress=False)
    killed = []

    def kill_the_first_shard_task():
        deadline = time.monotonic() + 60
        while not killed and time.monotonic() < deadline:
            for pid in _shard_task_pids():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                break
            time.sleep(0.02)

    assert connect(None, 2)
    try:
        killer = threading.Thread(target=kill_the_first_shard_task)
        killer.start()
        on_ray = build(recipe, out=tmp_path / "ray", limit=3, executor="ray", progress=False)
        killer.join()
    finally:
        ray.shutdown()
    assert killed
    assert on_ray.content_hash == local.content_hash
    out = tmp_path / "ray"
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


def _shard_task_pids() -> list[int]:
    """Processes whose title says they are running a shard task (Ray names a busy worker ray::<function>)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if stat.read_bytes().startswith(b"ray::_shard_task"):
                pids.append(int(stat.parent.name))
        except OSError:
            pass
    return pids


@needs_ray
def test_an_unreachable_cluster_is_one_line_exit_2_and_leaves_no_folder(small_demo, tmp_path, capsys):
    started = time.monotonic()
    code = main(["-q", "build", str(small_demo()), "--out", str(tmp_path / "out"), "--limit", "1",
                 "--executor", "ray", "--address", "127.0.0.1:1"])
    err = capsys.readouterr().err.splitlines()
    assert code == 2 and len(err) == 1 and "address: cannot reach the Ray cluster at '127.0.0.1:1'" in err[0]
    assert time.monotonic() - started < 60 and not (tmp_path / "out").exists()
