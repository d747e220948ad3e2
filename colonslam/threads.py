"""CPU thread defaults that stay fast when the laptop is busy with something else.

A torch CPU thread pool wider than the cores that are actually free is slower than one thread:
each parallel region ends at a barrier that waits for a worker the scheduler has parked behind
the other program, and OpenMP workers spin while they wait. The loop's work comes in many small
calls (LightGlue on a few hundred keypoints, one descriptor batch), so this cost dominates. The
default therefore leaves half the cores to the rest of the machine (one thread on a 2-core
laptop) and lets idle OpenMP workers sleep; ``colonslam --threads N`` sets the count, and
variables the user exported (``OMP_NUM_THREADS``, ``OMP_WAIT_POLICY``) are respected.
docs/benchmarks.md has the measurement behind the rule.
"""

from __future__ import annotations

import os
import sys


def usable_cores() -> int:
    """Cores this process may run on (a container's or ``taskset``'s limit, not the machine's)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def default_threads(cores: int | None = None) -> int:
    """Half the usable cores, at least one: the other half is for the browser and whatever else runs."""
    return max(1, (cores if cores is not None else usable_cores()) // 2)


def configure_threads(requested: int | None = None) -> int:
    """Set the thread count of torch, OpenMP, BLAS and OpenCV before (or after) they start; returns it.

    Environment variables only take effect in libraries not imported yet, so the libraries that
    already are get told directly.
    """
    if requested is None and os.environ.get("OMP_NUM_THREADS", "").isdigit() and int(os.environ["OMP_NUM_THREADS"]):
        threads = int(os.environ["OMP_NUM_THREADS"])
    else:
        threads = requested or default_threads()
    os.environ["OMP_NUM_THREADS"] = str(threads)
    os.environ["OPENCV_FOR_THREADS_NUM"] = str(threads)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(threads)
    return threads
