"""Benchmark of ``colonslam run`` on a busy machine: thread settings idle and beside busy processes.

A clinician's laptop always runs something else (the browser with the explorer at the least). This
bench runs the loop with the defaults on one sequence, cold (a fresh process, no feature cache),
idle and beside 1 / 2 busy processes that it starts and stops itself (each a plain Python loop
that keeps one core busy), for each thread setting asked for. It prints, per run, the wall time,
the loop's CPU time (user + system of the child process), the per-submap latency median / p95
(the decisions' own ``elapsed_ms``; their ``cpu_ms`` p95 too, which other programs barely move
when the loop runs one thread), and ratios to the idle run of the same setting; the
decisions of every run are compared with the first run's (thread counts must not change them).

    python bench/contention.py --sequence SEQ                     # the defaults, idle / 1 / 2 busy
    python bench/contention.py --sequence SEQ --threads 1 2 0 --wait-policy default passive
    python bench/contention.py --sequence SEQ --busy 0 1 --submaps 15   # a prefix, faster

``--threads user`` (the default) passes no flag: colonslam picks the count itself (half the cores);
a number passes ``--threads N``. ``--wait-policy colonslam`` (the default) exports nothing, so
colonslam's own choice holds (``OMP_WAIT_POLICY=PASSIVE``: idle OpenMP workers sleep); ``passive`` /
``active`` export that value; ``libgomp`` exports it empty, which colonslam leaves alone and the
OpenMP library ignores (with a warning): its own default (spin a while, then sleep), what runs did before
colonslam chose a policy. ``--threads 2 --wait-policy libgomp`` is thus the old default on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.io.sequence import find_submap_dirs  # noqa: E402
from colonslam.threads import default_threads, usable_cores  # noqa: E402

AS_USER = "user"  # no --threads flag / no variable: what `colonslam run` does by itself


def burn(stop_at: float, parent: int) -> None:
    """Keep one core busy (a plain Python loop, as a competing program would) until ``stop_at``.

    Bounded twice: by the time, and by the bench itself (it stops when the bench is killed).
    """
    x = 0
    while time.time() < stop_at and os.getppid() == parent:
        for _ in range(100_000):
            x = (x * 31 + 7) % 1_000_003


@dataclass
class Run:
    threads: str
    policy: str
    busy: int
    wall_s: float
    cpu_s: float
    median_s: float
    p95_s: float
    cpu_p95_s: float
    nodes: list[list[int]]


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]


def prefix_sequence(sequence: Path, count: int, into: Path) -> Path:
    """A sequence of the first ``count`` submaps (links, no copies), without labels."""
    into.mkdir(parents=True, exist_ok=True)
    if (sequence / "sequence.json").exists():
        shutil.copy(sequence / "sequence.json", into / "sequence.json")
    for folder in find_submap_dirs(sequence)[:count]:
        (into / folder.name).symlink_to(folder.resolve())
    return into


def run_once(sequence: Path, threads: str, policy: str, busy: int, extra: list[str], work: Path) -> Run:
    out = work / "map"
    command = [sys.executable, "-m", "colonslam.cli"]
    if threads != AS_USER:
        command += ["--threads", threads]
    command += ["run", str(sequence), "--out", str(out), "--overwrite", *extra]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
    if policy != "colonslam":
        env["OMP_WAIT_POLICY"] = {"passive": "PASSIVE", "active": "ACTIVE", "libgomp": ""}[policy]
    burners = []
    context = multiprocessing.get_context("spawn")
    if busy:
        stop_at = time.time() + 3600
        burners = [context.Process(target=burn, args=(stop_at, os.getpid()), daemon=True) for _ in range(busy)]
        for b in burners:
            b.start()
        time.sleep(1.0)
    try:
        start = time.perf_counter()
        log = work / "run.log"  # a file, not a pipe: a chatty child never blocks on a full pipe
        with open(log, "w") as stderr:
            child = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=stderr)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - start
        code = os.waitstatus_to_exitcode(status)
        if code != 0:
            raise SystemExit(f"colonslam run failed ({code}): {log.read_text()[-2000:]}")
    finally:
        for b in burners:
            b.terminate()
            b.join()
    decisions = json.loads((out / "map.json").read_text())
    latencies = [d["elapsed_ms"] / 1000 for d in decisions["decisions"]]
    cpu = [d.get("cpu_ms", 0.0) / 1000 for d in decisions["decisions"]]
    nodes = [sorted(n["submaps"]) for n in decisions["nodes"]]
    return Run(threads, policy, busy, wall, usage.ru_utime + usage.ru_stime, statistics.median(latencies),
               percentile(latencies, 0.95), percentile(cpu, 0.95), nodes)


def table(runs: list[Run]) -> str:
    rows = ["| threads | OpenMP wait | busy processes | wall s | CPU s | median s/submap | p95 s/submap "
            "| CPU p95 s/submap | wall / idle | CPU / idle | p95 / idle | same decisions |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    first = runs[0]
    for run in runs:
        idle = next((r for r in runs if (r.threads, r.policy, r.busy) == (run.threads, run.policy, 0)), None)

        def ratio(a: float, b: float | None) -> str:
            return f"{a / b:.2f}" if b else "-"

        rows.append(f"| {run.threads} | {run.policy} | {run.busy} | {run.wall_s:.0f} | {run.cpu_s:.0f} "
                    f"| {run.median_s:.2f} | {run.p95_s:.2f} | {run.cpu_p95_s:.2f} | {ratio(run.wall_s, idle and idle.wall_s)} "
                    f"| {ratio(run.cpu_s, idle and idle.cpu_s)} | {ratio(run.p95_s, idle and idle.p95_s)} "
                    f"| {'yes' if run.nodes == first.nodes else 'NO'} |")
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequence", required=True, type=Path)
    parser.add_argument("--threads", nargs="+", default=[AS_USER],
                        help=f"colonslam --threads per run ('{AS_USER}' = no flag: colonslam's default)")
    parser.add_argument("--wait-policy", nargs="+", default=["colonslam"],
                        choices=["colonslam", "passive", "active", "libgomp"])
    parser.add_argument("--busy", nargs="+", type=int, default=[0, 1, 2], help="competing busy processes")
    parser.add_argument("--submaps", type=int, help="only the first N submaps")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="passed to colonslam run")
    args = parser.parse_args()
    extra = [x for s in args.set for x in ("--set", s)]
    print(f"# colonslam run under contention: {platform.machine()} CPU, {usable_cores()} usable cores "
          f"(default threads {default_threads()}), Python {platform.python_version()}")
    with tempfile.TemporaryDirectory(prefix="colonslam-contention-") as tmp:
        work = Path(tmp)
        sequence = args.sequence
        if args.submaps:
            sequence = prefix_sequence(sequence, args.submaps, work / "sequence")
        print(f"# sequence {args.sequence} ({len(find_submap_dirs(sequence))} submaps), cold runs, "
              f"load average before {os.getloadavg()[0]:.1f}")
        runs = []
        for threads in args.threads:
            for policy in args.wait_policy:
                for busy in args.busy:
                    run = run_once(sequence, threads, policy, busy, extra, work)
                    runs.append(run)
                    print(f"  threads {threads}, wait {policy}, busy {busy}: wall {run.wall_s:.0f} s, "
                          f"CPU {run.cpu_s:.0f} s, p95 {run.p95_s:.2f} s (CPU p95 {run.cpu_p95_s:.2f} s), "
                          f"load {os.getloadavg()[0]:.1f}", flush=True)
        print()
        print(table(runs))


if __name__ == "__main__":
    main()
