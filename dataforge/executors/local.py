"""Shards in this process or in local worker processes.

A build with fewer shards than workers has its workers share the shards' episodes: each shard is cut into
parts of consecutive episodes (``worker.split_plan``, about two per worker), the workers render and encode the
parts, and this process writes each shard from its parts in order (``worker.assemble_shard``): the same files,
byte for byte, as one worker writing the whole shard, so a small build uses every core.

Local worker processes die with the build process and stop after their current episode when the build
fails, so nothing keeps writing into an output folder once its build is gone.
"""
from __future__ import annotations

import ctypes
import multiprocessing
import os
import queue
import signal
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from ..worker import assemble_shard, episode_batch_size, run_part, run_shard, split_plan
from .scheduling import progress_bar, work_order

_progress_queue = None
_abort = None
_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


class BuildAborted(Exception):
    """Raised in a worker between episodes once the build has failed elsewhere."""


class WorkerLost(Exception):
    """A worker process died without an answer (SIGKILL, the out-of-memory killer): one line saying so and
    that a rerun resumes (the CLI exits 1)."""

    def __init__(self):
        super().__init__("a worker process died (killed, e.g. by the out-of-memory killer); the shards finished "
                         "so far are kept and the same command resumes")


def run_local(variants, plans, total_samples: int, progress: bool = True):
    """Run ``plans`` in this process (one worker, or one episode) or in ``workers`` forked worker processes."""
    if variants[0][0].worker_count == 1 or (len(plans) == 1 and len(plans[0].episodes) == 1):
        yield from _run_inline(variants, plans, total_samples, progress)
    else:
        yield from _run_processes(variants, plans, total_samples, progress)


def _run_inline(variants, plans, total_samples, progress):
    with progress_bar(total_samples, progress) as bar:
        for plan in plans:
            yield run_shard(variants, plan, on_episode=bar.update)


def _init_worker(progress_queue, abort, parent_pid: int, started):
    global _progress_queue, _abort
    _progress_queue, _abort = progress_queue, abort
    _die_with_parent(parent_pid)
    with started.get_lock():  # the worker's index, for the factory of a closed-loop policy (dataforge.dagger)
        index, started.value = started.value, started.value + 1
    from ..dagger import set_worker_index
    set_worker_index(index)


def _die_with_parent(parent_pid: int) -> None:
    """On Linux, have the kernel kill this worker when the build process dies (even by SIGKILL); otherwise an
    orphan would go on writing shards into a folder that a rerun is resuming."""
    if not sys.platform.startswith("linux"):
        return
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent_pid:  # the build died before prctl took effect
        os._exit(1)


def _report(samples: int):
    if _abort.is_set():
        raise BuildAborted()
    _progress_queue.put(samples)


def _run_in_worker(variants, plan):
    return run_shard(variants, plan, on_episode=_report)


def _run_part_in_worker(variants, part):
    return run_part(variants, part, on_episode=_report)


PARTS_PER_WORKER = 2  # a shard shared by workers is cut into about this many parts per worker, to even them out


def _mp_context(recipe):
    # fork starts workers in milliseconds and shares the imported modules; renderers are created inside each
    # worker, never inherited. Elsewhere (macOS, Windows), and for a backend whose native library does not
    # survive a fork of a process that used it (``fork_safe = False``: OpenGL on Mesa), spawn is the safe choice.
    from ..render import renderer_factory

    fork_safe = getattr(renderer_factory(recipe.renderer.name), "fork_safe", True)
    method = "fork" if sys.platform.startswith("linux") and fork_safe else "spawn"
    return multiprocessing.get_context(method)


def _preload_renderer(recipe) -> None:
    """Import the renderer backend before forking, so that every worker does not pay for it (open3d takes
    about a second); importing starts no threads, and renderers are still created inside the workers."""
    from ..render import renderer_factory
    renderer_factory(recipe.renderer.name)


def _run_processes(variants, plans, total_samples, progress):
    context = _mp_context(variants[0][0])
    if context.get_start_method() == "fork":
        _preload_renderer(variants[0][0])
    plans = work_order(plans)
    progress_queue, abort = context.Queue(), context.Event()
    workers = variants[0][0].worker_count
    # fewer shards than workers: the workers share each shard's episodes (the module docstring)
    parts = {plan.name: split_plan(plan, -(-PARTS_PER_WORKER * workers // len(plans)),
                                   episode_batch_size(variants[0][0])) for plan in plans} \
        if len(plans) < workers else {}
    with progress_bar(total_samples, progress) as bar, \
            ProcessPoolExecutor(min(workers, sum(map(len, parts.values())) or len(plans)), mp_context=context,
                                initializer=_init_worker, initargs=(progress_queue, abort, os.getpid(), context.Value("i", 0))) as pool:
        if parts:
            tasks = {pool.submit(_run_part_in_worker, variants, part): (plan, i)
                     for plan in plans for i, part in enumerate(parts[plan.name])}
        else:
            tasks = {pool.submit(_run_in_worker, variants, plan): (plan, None) for plan in plans}
        made: dict[str, dict] = {plan.name: {} for plan in plans}  # a shared shard's parts made so far
        pending = set(tasks)
        try:
            while pending:
                finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                _drain(progress_queue, bar)
                for future in finished:
                    plan, part = tasks[future]
                    if part is None:
                        yield future.result()
                        continue
                    made[plan.name][part] = future.result()
                    if len(made[plan.name]) == len(parts[plan.name]):
                        done = made.pop(plan.name)
                        yield assemble_shard(variants, plan, [done[i] for i in range(len(done))])
            _drain(progress_queue, bar)
        except BaseException as err:
            abort.set()
            for future in pending:
                future.cancel()
            if isinstance(err, BrokenProcessPool):
                raise WorkerLost() from err
            raise


def _drain(progress_queue, bar):
    while True:
        try:
            bar.update(progress_queue.get_nowait())
        except queue.Empty:
            return
