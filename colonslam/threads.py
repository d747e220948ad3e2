"""CPU threads that stay fast when the laptop is busy with something else.

A torch thread pool splits every operation over its threads and ends each one at a barrier; the
loop's work comes in many small calls (LightGlue on a thousand keypoints, a descriptor batch of
eight images), so on a busy laptop each barrier waits for a thread the scheduler has parked
behind the other program, and a wider pool runs slower than one thread. ColonSLAM therefore runs
torch at one thread per call and puts the cores to work on whole independent calls instead: the
image pairs LightGlue tries next, the pre-filter's query images, the batches of a descriptor or
feature extraction (``parallel_map``). A call never waits for another, a worker the scheduler
parks costs only its own call, and every result is the one-thread result bit for bit, so the map
does not depend on the thread count. ``colonslam --threads N`` sets the count (default: every
usable core, at most four); ``OMP_NUM_THREADS`` exported by the user is read as the same count,
and processes a colonslam process starts inherit its count (``COLONSLAM_THREADS``).
Training, whose batches are large, runs torch with that many threads instead (``intra_op``).
docs/benchmarks.md has the measurements behind the rule.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

WORKERS_VARIABLE = "COLONSLAM_THREADS"
MAX_DEFAULT_WORKERS = 4  # beyond a few, trigger a's look-ahead matches pairs it will not need

_workers = 1
_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_inside = threading.local()


def usable_cores() -> int:
    """Cores this process may run on (a container's or ``taskset``'s limit, not the machine's)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def default_threads(cores: int | None = None) -> int:
    """Every usable core, at most ``MAX_DEFAULT_WORKERS``: idle workers sleep, so a busy laptop loses nothing."""
    return max(1, min(cores if cores is not None else usable_cores(), MAX_DEFAULT_WORKERS))


def configure_threads(requested: int | None = None) -> int:
    """Set the worker count, and torch, OpenMP and BLAS to one thread per call; returns the count.

    Environment variables only take effect in libraries not imported yet, so the libraries that
    already are get told directly. OpenCV's own pool gets half the count: its calls are the video
    front end's, which runs beside the loop's workers in ``colonslam live``.
    """
    global _workers
    threads = requested or _count_from_environment() or default_threads()
    os.environ[WORKERS_VARIABLE] = str(threads)  # what the processes this one starts inherit
    os.environ["OMP_NUM_THREADS"] = "1"
    opencv = max(1, threads // 2)
    os.environ["OPENCV_FOR_THREADS_NUM"] = str(opencv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(opencv)
    with _pool_lock:
        if threads != _workers:
            _shutdown_pool()
        _workers = threads
    return threads


def _count_from_environment() -> int | None:
    """The count a parent colonslam process passed down, else the user's ``OMP_NUM_THREADS``.

    The parent's own variable comes first: it sets ``OMP_NUM_THREADS`` to 1 for torch, which a
    child must not read as one worker.
    """
    for name in (WORKERS_VARIABLE, "OMP_NUM_THREADS"):
        value = os.environ.get(name, "")
        if value.isdigit() and int(value) > 0:
            return int(value)
    return None


def workers() -> int:
    """How many independent calls ``parallel_map`` runs at once."""
    return _workers


def parallel_map(fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
    """``[fn(x) for x in items]``, the calls spread over the workers; results in order.

    Runs in the calling thread when there is one worker or one item, inside a worker (no nesting,
    so a call cannot wait for a pool it occupies), and while torch itself runs several threads
    (``intra_op``), which would otherwise multiply. The first exception raised is re-raised.
    """
    items = list(items)
    if _workers <= 1 or len(items) <= 1 or getattr(_inside, "active", False) or _torch_threads() > 1:
        return [fn(x) for x in items]
    futures = [_get_pool().submit(_in_worker, fn, x) for x in items]
    return [f.result() for f in futures]


@contextmanager
def intra_op(threads: int | None = None) -> Iterator[int]:
    """torch at ``threads`` threads per call (default: the worker count) inside the block, for large
    batches such as training steps; ``parallel_map`` runs sequentially meanwhile."""
    import torch

    count = threads or _workers
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield count
    finally:
        torch.set_num_threads(before)


def _in_worker(fn: Callable[[T], R], item: T) -> R:
    _inside.active = True
    try:
        return fn(item)
    finally:
        _inside.active = False


def _get_pool() -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=_workers, thread_name_prefix="colonslam-worker")
        return _pool


def _shutdown_pool() -> None:
    global _pool
    if _pool is not None:
        _pool.shutdown(wait=False)
        _pool = None


def _forget_pool_in_child() -> None:
    """A forked child has none of the parent's worker threads: it starts over with one worker."""
    global _pool, _workers, _pool_lock
    _pool, _workers, _pool_lock = None, 1, threading.Lock()


def _torch_threads() -> int:
    return sys.modules["torch"].get_num_threads() if "torch" in sys.modules else 1


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool_in_child)
