"""A real multi-node Ray cluster on this machine: a node dies mid-build, and the build still finishes with the
local executor's dataset. Also the driver's watch over the cluster's nodes."""
import importlib.util
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from dataforge.builder import build
from dataforge.validate import validate

HEAD_IP, NODE2_IP = "127.0.0.2", "127.0.0.3"  # loopback addresses that Ray does not rewrite to the host's address
NODE_START_S = 180  # a node's start on a loaded 2-core machine (its agents import Ray: seconds each)
needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed")
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds Ray's processes through /proc")


def _free_port(ip: str) -> int:
    with socket.socket() as s:
        s.bind((ip, 0))
        return s.getsockname()[1]


class _Cluster:
    """`ray start --block` processes (one per node) sharing a temporary folder; each node listens on its own
    loopback address. Stopping it ends only the processes it started."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.nodes: dict[str, subprocess.Popen] = {}
        self.env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
        self.address = None

    def start(self, name: str, ip: str, resources: dict, cpus: int = 1) -> None:
        ports = ["--node-manager-port", "--object-manager-port", "--dashboard-agent-listen-port",
                 "--dashboard-agent-grpc-port", "--runtime-env-agent-port", "--metrics-export-port"]
        args = ["ray", "start", "--block", "--node-ip-address", ip, "--num-cpus", str(cpus),
                "--resources", json.dumps(resources), "--object-store-memory", str(80 * 2 ** 20),
                "--disable-usage-stats", "--include-log-monitor", "false"]
        for option in ports:
            args += [option, str(_free_port(ip))]
        if self.address is None:
            self.address = f"{ip}:{_free_port(ip)}"
            args += ["--head", "--port", self.address.split(":")[1], "--temp-dir", str(self.tmp),
                     "--include-dashboard", "false", "--dashboard-port", str(_free_port(ip))]
        else:
            args += ["--address", self.address]
        log = self.tmp / f"{name}.log"
        process = subprocess.Popen(args, env=self.env, stdout=log.open("w"), stderr=subprocess.STDOUT)
        self.nodes[name] = process
        deadline = time.monotonic() + NODE_START_S
        while "Ray runtime started" not in log.read_text():
            if process.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"ray start of {name} failed:\n{log.read_text()[-3000:]}")
            time.sleep(0.5)

    def raylet_pid(self, name: str) -> int:
        return next(pid for pid in _children(self.nodes[name].pid) if _comm(pid) == "raylet")

    def stop(self) -> None:
        for process in self.nodes.values():
            process.terminate()  # `ray start --block` stops its node's processes
        for process in self.nodes.values():
            try:
                process.wait(60)
            except subprocess.TimeoutExpired:
                process.kill()
        for pid in _pids_mentioning(str(self.tmp)):  # what a node left running (none, normally)
            os.kill(pid, signal.SIGKILL)
        shutil.rmtree(self.tmp, ignore_errors=True)


def _proc(pid: int, name: str) -> bytes:
    try:
        return Path(f"/proc/{pid}/{name}").read_bytes()
    except OSError:
        return b""


def _comm(pid: int) -> str:
    return _proc(pid, "comm").decode().strip()


def _children(parent: int) -> list[int]:
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        fields = _proc(int(stat.parent.name), "stat").rsplit(b")", 1)[-1].split()
        if len(fields) > 1 and int(fields[1]) == parent:
            pids.append(int(stat.parent.name))
    return pids


def _pids_mentioning(text: str) -> list[int]:
    return [int(p.parent.name) for p in Path("/proc").glob("[0-9]*/cmdline")
            if text.encode() in _proc(int(p.parent.name), "cmdline")]


@pytest.fixture
def ray_cluster():
    """A head node (1 CPU, resource ``head``) and a second node (1 CPU, resource ``node2``)."""
    cluster = _Cluster(Path(tempfile.mkdtemp(prefix="dfray", dir="/tmp")))  # short: Ray's socket paths
    try:
        cluster.start("head", HEAD_IP, {"head": 1})
        cluster.start("node2", NODE2_IP, {"node2": 1})
        yield cluster
    finally:
        cluster.stop()


class _Lines:
    """The lines a process writes to a pipe, read by a thread."""

    def __init__(self, pipe):
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(pipe,), daemon=True)
        self._thread.start()

    def _read(self, pipe):
        for line in pipe:
            self.lines.append(line.rstrip("\n"))

    def first(self, pattern: str) -> re.Match | None:
        return next(iter(self.all(pattern)), None)

    def all(self, pattern: str) -> list[re.Match]:
        return [m for line in list(self.lines) for m in [re.search(pattern, line)] if m]

    def text(self) -> str:
        self._thread.join(10)
        return "\n".join(self.lines)


def _wait_for(condition, what: str, process: subprocess.Popen, timeout_s: float = 300):
    deadline = time.monotonic() + timeout_s
    while not (found := condition()):
        if process.poll() is not None or time.monotonic() > deadline:
            pytest.fail(f"gave up waiting for {what} (driver exit {process.poll()})")
        time.sleep(0.02)
    return found


def _shard_tasks(raylet: int) -> list[int]:
    """The worker processes of node ``raylet`` running a shard."""
    return [pid for pid in _children(raylet) if _proc(pid, "cmdline").startswith(b"ray::_shard_task")]


def _send(pids, signum: int) -> None:
    for pid in pids:
        try:
            os.kill(pid, signum)
        except ProcessLookupError:
            pass


def _running_on(log: _Lines, ip: str) -> set[str]:
    """The shards that the driver's log says started on node ``ip`` and did not finish there."""
    started = {m[1] for m in log.all(rf"(shard-\d+) started on node {ip} ")}
    return started - {m[1] for m in log.all(rf"(shard-\d+) done on node {ip} ")}


@needs_ray
@linux_only
@pytest.mark.slow
def test_a_node_that_dies_mid_build_has_its_shard_redone_and_the_dataset_is_the_local_one(
        ray_cluster, eco_tiny_recipe, tmp_path):
    """Node 2 dies (its raylet and its running shard task killed) once it has finished a shard and started
    another: the build finishes on the head, the shard it was running is redone there, and the dataset is
    the local executor's, with no partial file."""
    shards = 10
    recipe = eco_tiny_recipe(shards)
    out = tmp_path / "on_cluster"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    driver = subprocess.Popen([sys.executable, "-m", "dataforge.cli", "-v", "build", str(recipe), "--executor",
                               "ray", "--address", ray_cluster.address, "--out", str(out)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log = _Lines(driver.stdout)
    held_on_head: set[int] = set()
    try:
        head, raylet = ray_cluster.raylet_pid("head"), ray_cluster.raylet_pid("node2")

        def node2_busy_after_its_first_shard() -> list[int]:
            # the head's shard stays stopped meanwhile, so node 2 takes the next shards however the nodes race
            for pid in set(_shard_tasks(head)) - held_on_head:
                os.kill(pid, signal.SIGSTOP)
                held_on_head.add(pid)
            return _shard_tasks(raylet) if log.first(rf"done on node {NODE2_IP} ") else []

        while True:
            busy = _wait_for(node2_busy_after_its_first_shard, "node 2's second shard", driver)
            for pid in busy:
                os.kill(pid, signal.SIGSTOP)  # the node hangs mid-shard...
            time.sleep(1.0)  # (a result already on its way reaches the driver's log)
            if _running_on(log, NODE2_IP):
                break
            for pid in busy:  # that shard had just finished: wait for node 2's next one
                os.kill(pid, signal.SIGCONT)
        _send(held_on_head, signal.SIGCONT)
        os.kill(raylet, signal.SIGKILL)  # ...and is gone
        for pid in busy:
            os.kill(pid, signal.SIGKILL)
        assert driver.wait(300) == 0, log.text()
    finally:
        _send(held_on_head, signal.SIGCONT)
        if driver.poll() is None:
            driver.kill()
    text = log.text()

    done = {m[1]: m[2] for m in log.all(r"(shard-\d+) done on node ([\d.]+) ")}
    redone = _running_on(log, NODE2_IP)
    assert len(done) == shards and NODE2_IP in done.values() and HEAD_IP in done.values(), text
    assert len(redone) == 1 and done[redone.pop()] == HEAD_IP, text

    local = build(recipe, out=tmp_path / "local", workers=1, progress=False)
    assert re.search(rf"content hash {local.content_hash}", text), text
    assert validate(out, progress=False) == []
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


def _node(node_id: str, alive: bool = True, cpus: float = 1.0) -> dict:
    """A node as ``ray.nodes()`` describes it (the fields the watch reads)."""
    return {"NodeID": node_id, "NodeManagerAddress": f"10.0.0.{node_id[-1]}", "Alive": alive,
            "Resources": {"CPU": cpus, "memory": 1e9} if cpus else {"memory": 1e9}}


class _Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_the_node_watch_names_a_lost_nodes_shards_and_gives_up_once_no_node_has_a_cpu(caplog):
    from dataforge.executors.ray_cluster import NODE_CHECK_SECONDS, ClusterLost, Node, NodeWatch, _ShardRun

    clock = _Clock()
    watch = NodeWatch(wait_seconds=30, clock=clock)
    running = _ShardRun(plan=type("Plan", (), {"name": "shard-00007"})(), task=None)
    running.node = Node("node2", "10.0.0.2")
    head = _node("head1", cpus=0)  # a head that runs no tasks, as on most clusters
    watch.check(lambda: [head, _node("node2")], [running])
    assert not caplog.records

    clock.now += NODE_CHECK_SECONDS
    watch.check(lambda: [head, _node("node2", alive=False)], [running])
    assert [r.getMessage() for r in caplog.records] == [
        "Ray node 10.0.0.2 (node2) is gone; Ray reruns its shards on the other nodes: shard-00007"]

    for _ in range(14):  # 28 s with no CPU: still waiting (an autoscaler may be starting nodes)
        clock.now += NODE_CHECK_SECONDS
        watch.check(lambda: [head], [running])
    clock.now += NODE_CHECK_SECONDS
    watch.check(lambda: [head, _node("node3")], [running])   # a node with a CPU came: the wait starts over
    for _ in range(15):  # 28 s with no CPU since the first of these checks
        clock.now += NODE_CHECK_SECONDS
        watch.check(lambda: [head], [running])
    clock.now += NODE_CHECK_SECONDS
    with pytest.raises(ClusterLost, match=r"no node of the Ray cluster has had a free CPU for 30 s \(1 nodes "
                                          r"alive, 1 shards not done\); the finished shards are kept"):
        watch.check(lambda: [head], [running])
    assert len(caplog.records) == 2  # node3 is gone too, logged once
