"""`colonslam batch` wall time: N simulated sequences one after another vs on Ray with 1 and 2 workers.

  sequential   `colonslam batch --sequential`: the sequences one after another in one process
               (torch uses every core), the reference; also with `--threads 1`, the same work as
               one Ray worker does without Ray;
  ray 1 / 2    `colonslam batch --workers 1|2`: Ray embedded on this machine, one CPU per task;
  overhead     what Ray adds per task: the round trip of an empty task on a warm Ray, and Ray's
               start-up (paid once per batch).

Each configuration runs as its own `colonslam batch` process into a fresh output folder, so no
run reuses another's models or descriptor caches; "wall" is the whole command, "batch" the part
after start-up (what summary.md reports). Ratios are against the sequential run of the same
invocation; on a shared machine compare ratios, not seconds (the load is printed).

    .venv/bin/python bench/batch.py [--sequences 4] [--profile tiny] [--mode retrieval] [--data DIR]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SEED = 100  # benchmarks use seeds 100-199


def simulate(data: Path, profile: str, n: int) -> list[Path]:
    """The bench's sequences, simulated once (through the executor: Ray when installed)."""
    from colonslam.executor import make_executor, map_ordered

    paths = [data / f"{profile}_{SEED + i}" for i in range(n)]
    todo = [p for p in paths if not (p / "labels.txt").exists()]
    if todo:
        print(f"simulating {len(todo)} {profile} sequences into {data}", flush=True)
        seeds = {p: SEED + paths.index(p) for p in todo}
        executor = make_executor(log=print)
        map_ordered(executor, _simulate_one, [(p, profile, seeds[p]) for p in todo])
        if executor.name == "ray":
            import ray

            ray.shutdown()
    return paths


def _simulate_one(item: tuple[Path, str, int]) -> None:
    from colonslam.sim.sequences import simulate_profile

    path, profile, seed = item
    simulate_profile(path, profile, seed=seed, overwrite=True)


def run_batch(paths: list[Path], mode: str, extra: list[str], out: Path) -> tuple[float, float]:
    """(wall seconds of the command, seconds after start-up as summary.md reports them)."""
    shutil.rmtree(out, ignore_errors=True)
    threads = extra[:2] if extra[:1] == ["--threads"] else []
    command = [sys.executable, "-m", "colonslam.cli", *threads, "batch", *map(str, paths), "--out", str(out),
               "--mode", mode, *extra[len(threads):]]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        sys.exit(f"bench/batch.py: {' '.join(command)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    match = re.search(r"in ([0-9.]+) s;", (out / "summary.md").read_text())
    return wall, float(match.group(1)) if match else float("nan")


def ray_overhead(tasks: int = 200) -> tuple[float, float]:
    """(Ray start-up seconds, median milliseconds per empty task on a warm Ray, one at a time)."""
    from colonslam.executor import RayExecutor

    start = time.perf_counter()
    executor = RayExecutor(workers=1)
    startup = time.perf_counter() - start
    list(executor.run(_nothing, list(range(4))))  # start the worker process
    times = []
    for i in range(tasks):
        t = time.perf_counter()
        list(executor.run(_nothing, [i]))
        times.append((time.perf_counter() - t) * 1000.0)
    import ray

    ray.shutdown()
    return startup, statistics.median(times)


def _nothing(item):
    return item


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=4)
    parser.add_argument("--profile", default="tiny")
    parser.add_argument("--mode", default="retrieval")
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "colonslam-bench-batch")
    args = parser.parse_args()
    try:
        import ray  # noqa: F401
    except ImportError:
        sys.exit("bench/batch.py needs Ray: pip install 'colonslam[distributed]'")
    paths = simulate(args.data, args.profile, args.sequences)
    keyframes = sum(len(list(p.glob("*/KeyFrames/*"))) for p in paths)
    print(f"{len(paths)} {args.profile} sequences ({keyframes} keyframes), mode {args.mode}; "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    work = args.data / "out"
    rows = []
    configurations = (("sequential", ["--sequential"]), ("sequential, 1 thread", ["--threads", "1", "--sequential"]),
                      ("ray, 1 worker", ["--workers", "1"]), ("ray, 2 workers", ["--workers", "2"]))
    for label, extra in configurations:
        wall, batch = run_batch(paths, args.mode, extra, work / label.replace(" ", "").replace(",", "_"))
        rows.append((label, wall, batch))
        print(f"  {label:<21} wall {wall:6.1f} s   batch {batch:6.1f} s", flush=True)
    base_wall, base_batch = rows[0][1], rows[0][2]
    print("\n| configuration | wall (s) | batch (s) | speed-up (wall) | speed-up (batch) |")
    print("|---|---:|---:|---:|---:|")
    for label, wall, batch in rows:
        print(f"| {label} | {wall:.1f} | {batch:.1f} | {base_wall / wall:.2f}x | {base_batch / batch:.2f}x |")
    startup, per_task = ray_overhead()
    one_thread, one_worker = rows[1][2], rows[2][2]
    print(f"\nRay overhead: start-up {startup:.1f} s per batch; {per_task:.1f} ms per task (empty task, warm "
          f"worker, median of 200); a sequence on 1 Ray worker vs 1 thread in-process: "
          f"{(one_worker - one_thread) / len(paths):+.1f} s per sequence; load average {os.getloadavg()[0]:.1f} at "
          f"the end")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
