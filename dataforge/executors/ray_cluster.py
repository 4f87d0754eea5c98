"""Shards as Ray tasks, on an existing cluster or on a local Ray started for the build.

    dataforge build recipe.yaml --executor ray                  # local Ray with `workers` CPUs
    dataforge build recipe.yaml --executor ray --address auto   # the cluster `ray start` runs on this machine

Each shard is one task of one CPU that runs ``worker.shard_work`` and writes its files straight into
``output.dir``, so on a multi-node cluster that folder must be shared (NFS, a mounted bucket) and dataforge
installed on every node. Shard files are atomic and named by the plan, so Ray may rerun a task whose worker
died (``max_retries``) without harm. On an existing cluster every free CPU takes shards; ``workers`` only
sizes a local Ray.
"""
from __future__ import annotations

import logging
import os
import socket
from itertools import islice
from pathlib import Path

from ..errors import InputError
from ..worker import shard_work
from .scheduling import progress_bar, work_order

MAX_RETRIES = 3  # reruns of a shard task whose worker process or node died (not of errors it raised)
POLL_SECONDS = 0.25
IN_FLIGHT_PER_CPU = 2
MIN_IN_FLIGHT = 16
CANCEL_WAIT_SECONDS = 10.0
CONNECT_TIMEOUT_S = 30.0  # how long a cluster address may take to accept a connection before the build stops
INSTALL_HINT = "pip install 'vln-dataforge[ray]'"


def run_ray(variants, plans, total_samples: int, progress: bool = True, address: str | None = None):
    """Run ``plans`` for the ``(recipe, out_dir)`` variants as Ray tasks, yielding ``(records, timings)`` per
    finished shard (in finishing order) and driving one progress bar of samples, updated per episode.

    ``address`` is a Ray cluster address ("auto", "host:port", "ray://host:10001"); None uses $RAY_ADDRESS if
    set, else starts a local Ray with ``workers`` CPUs and shuts it down afterwards.
    """
    ray = _import_ray()
    started_here = connect(address, variants[0][0].workers)
    try:
        # A streaming generator task reports each episode's samples as it goes, with no extra process (an
        # actor counting them cost a worker's start-up). Its yields are one per episode, the same in every
        # attempt, so a rerun after a worker died replays them without counting any twice.
        shard_task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, num_returns="streaming")(_shard_task)
        variants_ref = ray.put(variants)
        # Ray serializes a task's arguments when it is submitted, and a shard plan pickles as its episodes: a
        # window of tasks is submitted, one more as each finishes, so the driver never holds every episode.
        queued = iter(work_order(plans))
        pending = [shard_task.remote(variants_ref, plan) for plan in islice(queued, in_flight_tasks(ray))]
        with progress_bar(total_samples, progress) as bar:
            try:
                while pending:
                    ready, _ = ray.wait(pending, num_returns=len(pending), timeout=POLL_SECONDS)
                    for task in ready:
                        for value in _ready_values(ray, task):
                            if isinstance(value, int):
                                bar.update(value)
                            else:
                                _check_visible(value[0], variants)
                                yield value
                        if task.is_finished():
                            pending.remove(task)
                            pending.extend(shard_task.remote(variants_ref, plan) for plan in islice(queued, 1))
            except BaseException:
                for task in pending:
                    ray.cancel(task, force=True)
                if pending:  # let the killed tasks go before the caller cleans up the folder they wrote to
                    ray.wait(pending, num_returns=len(pending), timeout=CANCEL_WAIT_SECONDS)
                raise
    finally:
        if started_here:
            ray.shutdown()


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
    """Yields the samples of each episode done, then the shard's ``(records, timings)``."""
    import cv2

    # One Ray worker per CPU: OpenCV's own thread pool would only make the workers compete for the cores.
    # (Ray workers are fresh processes; in a forked local worker this call can deadlock on the parent's pool.)
    cv2.setNumThreads(1)
    yield (yield from shard_work(variants, plan))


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
    for record, (_, out_dir) in zip(records, variants):
        for file in record["files"].values():
            if not (Path(out_dir) / file["path"]).is_file():
                raise InputError(out_dir, "output.dir",
                                 f"{file['path']} was written by a Ray worker but is not visible here; on a "
                                 "multi-node cluster output.dir must be a folder shared by every node")
