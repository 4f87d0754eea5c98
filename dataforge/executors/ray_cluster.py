"""Shards as Ray tasks, on an existing cluster or on a local Ray started for the build.

    dataforge build recipe.yaml --executor ray                  # local Ray with `workers` CPUs
    dataforge build recipe.yaml --executor ray --address auto   # the cluster `ray start` runs on this machine

Each shard is one task of one CPU that runs ``worker.shard_work`` and writes its files straight into
``output.dir``, so on a multi-node cluster that folder must be shared (NFS, a mounted bucket) and dataforge
installed on every node. Shard files are atomic and named by the plan, so Ray may rerun a task whose worker
or node died (``max_retries``) without harm. On an existing cluster every free CPU takes shards; ``workers``
only sizes a local Ray.

The driver looks at the cluster's nodes every ``NODE_CHECK_SECONDS``: a node that is gone is logged with the
shards that were running there (Ray reruns them elsewhere), and when no alive node has had a CPU for
``$DATAFORGE_RAY_NODE_WAIT_S`` seconds the build stops with ``ClusterLost``, keeping its finished shards for a
rerun to resume. Where each shard ran is logged at debug level (``-v``); it is in no output file, so the
dataset's bytes do not depend on the cluster.
"""
from __future__ import annotations

import logging
import os
import socket
import time
from itertools import islice
from typing import NamedTuple

from ..errors import InputError
from ..worker import shard_work, unseen_files
from .scheduling import progress_bar, work_order

MAX_RETRIES = 3  # reruns of a shard task whose worker process or node died (not of errors it raised)
POLL_SECONDS = 0.25
NODE_CHECK_SECONDS = 2.0
# How long the build waits for a CPU when no alive node has one (the nodes died, or an autoscaler is still
# starting them: cloud nodes take minutes) before it stops with ClusterLost.
NODE_WAIT_ENV = "DATAFORGE_RAY_NODE_WAIT_S"
DEFAULT_NODE_WAIT_S = 600.0
IN_FLIGHT_PER_CPU = 2
MIN_IN_FLIGHT = 16
CANCEL_WAIT_SECONDS = 10.0
CONNECT_TIMEOUT_S = 30.0  # how long a cluster address may take to accept a connection before the build stops
INSTALL_HINT = "pip install 'vln-dataforge[ray]'"

log = logging.getLogger(__name__)


class ClusterLost(RuntimeError):
    """No alive node of the Ray cluster has had a CPU for the node wait: the build cannot go on. Not an
    InputError, so a fresh build's finished shards are kept for a rerun to resume."""


class Node(NamedTuple):
    """A Ray node, as a shard task reports where it runs."""

    id: str
    ip: str

    def __str__(self) -> str:
        return f"{self.ip} ({self.id[:8]})"


def run_ray(variants, plans, total_samples: int, progress: bool = True, address: str | None = None):
    """Run ``plans`` for the ``(recipe, out_dir)`` variants as Ray tasks, yielding ``(records, timings)`` per
    finished shard (in finishing order) and driving one progress bar of samples, updated per episode.

    ``address`` is a Ray cluster address ("auto", "host:port", "ray://host:10001"); None uses $RAY_ADDRESS if
    set, else starts a local Ray with ``workers`` CPUs and shuts it down afterwards.
    """
    ray = _import_ray()
    nodes = NodeWatch(node_wait_seconds())
    started_here = connect(address, variants[0][0].worker_count)
    try:
        # A streaming generator task reports where it runs and each episode's samples as it goes, with no extra
        # process (an actor counting them cost a worker's start-up). Its yields are the same in every attempt,
        # and Ray delivers each index once, so a rerun after a worker or node died counts nothing twice.
        # a closed-loop policy may need a GPU per task (dagger.num_gpus): Ray then sets CUDA_VISIBLE_DEVICES
        dagger = variants[0][0].dagger
        gpus = dagger.num_gpus if dagger.enabled else 0
        if started_here:
            _check_local_gpus(ray, gpus, variants[0][0].source)
        shard_task = ray.remote(num_cpus=1, num_gpus=gpus,
                                max_retries=MAX_RETRIES, num_returns="streaming")(_shard_task)
        variants_ref = ray.put(variants)
        # Ray serializes a task's arguments when it is submitted, and a shard plan pickles as its episodes: a
        # window of tasks is submitted, one more as each finishes, so the driver never holds every episode.
        queued = iter(work_order(plans))
        pending = [_ShardRun(plan, shard_task.remote(variants_ref, plan))
                   for plan in islice(queued, in_flight_tasks(ray))]
        with progress_bar(total_samples, progress) as bar:
            try:
                while pending:
                    ready, _ = ray.wait([run.task for run in pending], num_returns=len(pending),
                                        timeout=POLL_SECONDS)
                    for run in [run for run in pending if run.task in ready]:
                        for value in _ready_values(ray, run.task):
                            if isinstance(value, Node):
                                run.node = value
                                log.debug("%s started on node %s", run.plan.name, value)
                            elif isinstance(value, int):
                                bar.update(value)
                            else:
                                records, timings, node = value
                                log.debug("%s done on node %s", run.plan.name, node)
                                _check_visible(records, variants)
                                yield records, timings
                        if run.task.is_finished():
                            pending.remove(run)
                            pending.extend(_ShardRun(plan, shard_task.remote(variants_ref, plan))
                                           for plan in islice(queued, 1))
                    nodes.check(ray.nodes, pending)
            except BaseException:
                for run in pending:
                    ray.cancel(run.task, force=True)
                if pending:  # let the killed tasks go before the caller cleans up the folder they wrote to
                    ray.wait([run.task for run in pending], num_returns=len(pending), timeout=CANCEL_WAIT_SECONDS)
                raise
    finally:
        if started_here:
            ray.shutdown()


def _check_local_gpus(ray, gpus_per_task: float, source: str) -> None:
    """InputError (naming dagger.num_gpus) when the local Ray started here has fewer GPUs than a task asks
    for: its tasks would wait for them for ever (a cluster of one's own may add GPU nodes; this one cannot)."""
    have = ray.cluster_resources().get("GPU", 0)
    if gpus_per_task > have:
        raise InputError(source, "dagger.num_gpus", f"each task asks for {gpus_per_task:g} GPU, and the local "
                                                    f"Ray started here has {have:g}: set it to 0, or give --address "
                                                    "of a cluster with GPUs")


class _ShardRun:
    """A shard's task and the node its first attempt started on (None until it reports)."""

    def __init__(self, plan, task):
        self.plan, self.task, self.node = plan, task, None


def node_wait_seconds() -> float:
    """``$DATAFORGE_RAY_NODE_WAIT_S``, else ``DEFAULT_NODE_WAIT_S``."""
    text = os.environ.get(NODE_WAIT_ENV, "").strip()
    if not text:
        return DEFAULT_NODE_WAIT_S
    try:
        seconds = float(text)
    except ValueError:
        seconds = -1.0
    if not seconds > 0:
        raise InputError("", NODE_WAIT_ENV, f"must be a number of seconds > 0, not {text!r}")
    return seconds


class NodeWatch:
    """The driver's view of the cluster's nodes, refreshed at most every ``NODE_CHECK_SECONDS``: logs each
    node that is gone (with the shards it was running) once, and raises ClusterLost once no alive node has
    had a CPU for ``wait_seconds``."""

    def __init__(self, wait_seconds: float, clock=time.monotonic):
        self.wait_seconds, self.clock = wait_seconds, clock
        self.alive: dict[str, str] | None = None  # node id -> ip, as last seen
        self._next_check = 0.0
        self._no_cpu_since: float | None = None

    def check(self, list_nodes, pending: list[_ShardRun]) -> None:
        """``list_nodes()``: the nodes as ``ray.nodes()`` gives them."""
        now = self.clock()
        if now < self._next_check:
            return
        self._next_check = now + NODE_CHECK_SECONDS
        nodes = list_nodes()
        alive = {node["NodeID"]: node["NodeManagerAddress"] for node in nodes if node["Alive"]}
        for node_id in sorted(set(self.alive or {}) - set(alive)):
            running = [run.plan.name for run in pending if run.node is not None and run.node.id == node_id]
            log.warning("Ray node %s is gone%s", Node(node_id, self.alive[node_id]),
                        f"; Ray reruns its shards on the other nodes: {', '.join(running)}" if running else "")
        self.alive = alive
        if sum(node["Resources"].get("CPU", 0) for node in nodes if node["Alive"]) >= 1:
            self._no_cpu_since = None
            return
        self._no_cpu_since = now if self._no_cpu_since is None else self._no_cpu_since
        if now - self._no_cpu_since >= self.wait_seconds:
            raise ClusterLost(f"no node of the Ray cluster has had a free CPU for {self.wait_seconds:g} s "
                              f"({len(alive)} nodes alive, {len(pending)} shards not done); the finished "
                              f"shards are kept: rerun the build to resume ({NODE_WAIT_ENV} sets the wait)")


def in_flight_tasks(ray) -> int:
    """How many shard tasks are submitted at a time: ``IN_FLIGHT_PER_CPU`` per CPU of the cluster now, at
    least ``MIN_IN_FLIGHT`` (an autoscaling cluster grows on the demand it sees)."""
    return max(MIN_IN_FLIGHT, IN_FLIGHT_PER_CPU * int(ray.cluster_resources().get("CPU", 1)))


def _import_ray():
    try:
        import ray
    except ImportError:
        raise InputError("", "executor", f"executor 'ray' needs Ray, which is not installed: {INSTALL_HINT}") \
            from None
    return ray


def connect(address: str | None = None, workers: int = 1) -> bool:
    """Connect this process to Ray unless it already is: to the cluster at ``address`` (or $RAY_ADDRESS), else
    to a new local Ray with ``workers`` CPUs, started quietly. True when a local Ray was started, which the
    caller shuts down (``ray.shutdown()``)."""
    ray = _import_ray()
    address = address or os.environ.get("RAY_ADDRESS") or None
    if ray.is_initialized():
        return False
    if address is None:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report from a throwaway instance
        # "local": a fresh instance even when `ray start` left a cluster on this machine. Errors come back as
        # exceptions; Ray's start-up notices and worker output would only tear the progress bar.
        ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.ERROR, object_store_memory=_LOCAL_OBJECT_STORE_BYTES)
        return True
    _check_reachable(address)
    try:
        ray.init(address=address, include_dashboard=False, logging_level=logging.WARNING)
    except (ConnectionError, ValueError, RuntimeError) as err:
        raise InputError("", "address", f"cannot connect to the Ray cluster at {address!r}: {err}") from None
    return False


def _check_reachable(address: str) -> None:
    """InputError unless the "host:port" (or "ray://host:port") of ``address`` accepts a TCP connection within
    ``CONNECT_TIMEOUT_S``: ray.init retries an unreachable cluster for minutes. "auto" is left to Ray."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as err:
        reason = "no answer" if isinstance(err, TimeoutError) else (err.strerror or str(err))
        raise InputError("", "address", f"cannot reach the Ray cluster at {address!r} within "
                                        f"{CONNECT_TIMEOUT_S:g} s ({reason}); is `ray start` running there?") \
            from None


# Tasks exchange only recipes, plans and shard records; Ray's default (30 % of RAM) would reserve gigabytes.
_LOCAL_OBJECT_STORE_BYTES = 128 * 1024 * 1024


def _shard_task(variants, plan):
    """Yields the Node it runs on, the samples of each episode done, then the shard's ``(records, timings,
    node)``."""
    import cv2
    import ray

    # One Ray worker per CPU: OpenCV's own thread pool would only make the workers compete for the cores.
    # (Ray workers are fresh processes; in a forked local worker this call can deadlock on the parent's pool.)
    cv2.setNumThreads(1)
    node = Node(ray.get_runtime_context().get_node_id(), ray.util.get_node_ip_address())
    yield node
    records, timings = yield from shard_work(variants, plan)
    yield records, timings, node


def _ready_values(ray, task):
    """The values that the streaming task ``task`` has ready now, without waiting."""
    while task.next_ready():
        try:
            ref = next(task)
        except StopIteration:  # the stream ended between the two calls
            return
        yield _result(ray, ref)


def _result(ray, ref):
    """A finished task's ``(records, timings)``; an InputError raised in the task is re-raised as it is."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as err:
        if isinstance(err.cause, InputError):
            raise err.cause from None
        raise


def _check_visible(records: list[dict], variants) -> None:
    """Fail early when a worker wrote shard files this machine cannot see (output.dir not shared)."""
    unseen = unseen_files(variants, records)
    if unseen:
        out_dir, path = unseen[0]
        raise InputError(out_dir, "output.dir", f"{path} was written by a Ray worker but is not visible here; on "
                                                "a multi-node cluster output.dir must be a folder shared by every "
                                                "node or an object store (s3://bucket/prefix)")
