"""``colonslam live`` on a video at its own speed: lag, skipped frames, CPU and memory over time.

Runs the real command (the mapping process and the explorer process, no browser attached) on one
input and samples both processes once a second from /proc: CPU seconds and resident memory. At the
end it reads the run's ``live.json`` and prints

1. the lag of every decision (video time when the decision was saved minus the time the submap's
   video ended): median, p95, max (target on a 2-core CPU, 25-fps video at its own speed: p95 <= 10 s);
2. frames skipped by the front end, by reason (``late``: the machine fell behind the video), and the
   most submaps ever waiting for the loop (bounded by construction: a queue of 2);
3. CPU (cores used, per process) and memory: resident memory of the mapping process after its first
   decision and at the end, and the growth between them (target < 10 %);
4. with ``--compare``: ``colonslam run`` on the live run's own submaps with the same settings, and
   whether every decision is the same (all fields but the time each took).

    .venv/bin/python bench/live.py --simulate demo:905:8 --work runs/live-bench --compare
    .venv/bin/python bench/live.py --input runs/live-bench/video-905/video.mp4 \\
        --camera runs/live-bench/video-905/camera.json --work runs/live-bench --compare
    .venv/bin/python bench/live.py --input SEQUENCE --as-fast-as-possible --work runs/live-bench   # replay
    .venv/bin/python bench/live.py --concat SEQ1 SEQ2 ... --as-fast-as-possible   # a long exploration: memory
    .venv/bin/python bench/live.py --input VIDEO --code ../other-checkout --tag=-other --speed 0.3   # A/B, busy machine

Seeds 900-999 are kept for measurement and never used to tune the front end or the loop.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.evaluation.tables import machine_description
from colonslam.live.status import quantile
from colonslam.threads import configure_threads, default_threads
from colonslam.topo.map import load_map

TICKS = os.sysconf("SC_CLK_TCK")


def render(spec: str, fps: float, work: Path) -> tuple[Path, Path]:
    profile, seed, submaps = spec.split(":")
    out = work / f"video-{seed}"
    if not (out / "camera.json").is_file():
        subprocess.run([sys.executable, "-m", "colonslam.cli", "simulate-video", "--profile", profile, "--seed", seed,
                        "--submaps", submaps, "--fps", str(fps), "--format", "mp4", "--out", str(out), "--overwrite"],
                       check=True, cwd=REPO)
    return out / "video.mp4", out / "camera.json"


def concatenate(sequences: list[Path], out: Path) -> Path:
    """One long sequence of several, back to back (hard links; keyframe times shifted to follow on):
    a long exploration for the memory figures where no such sequence exists."""
    if (out / "sequence.json").is_file():
        return out
    from colonslam.io.sequence import read_sequence

    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    offset, index, first = 0.0, 0, None
    for root in sequences:
        sequence = read_sequence(root)
        first = first or sequence
        for submap in sequence.submaps:
            folder = tmp / f"{index:04d}"
            (folder / "KeyFrames").mkdir(parents=True)
            for kf in submap.keyframes:
                os.link(kf.image_path, folder / "KeyFrames" / kf.image_path.name)
            entries = [{"image": kf.image_path.name, "frame": kf.frame, "t": round(offset + (kf.timestamp or 0), 3)}
                       for kf in submap.keyframes]
            (folder / "keyframes.json").write_text(json.dumps(entries))
            index += 1
        offset += max(kf.timestamp or 0 for s in sequence.submaps for kf in s.keyframes) + 1.0
    meta = json.loads((Path(sequences[0]) / "sequence.json").read_text())
    meta.update(name=out.name, source=f"{len(sequences)} sequences back to back")
    (tmp / "sequence.json").write_text(json.dumps(meta))
    tmp.rename(out)
    return out


def sample(pid: int) -> tuple[float, float] | None:
    """(CPU seconds, resident MiB) of a process, or None when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    cpu = (int(fields[11]) + int(fields[12])) / TICKS
    rss = int(re.search(r"VmRSS:\s+(\d+)", status).group(1)) / 1024 if "VmRSS" in status else 0.0
    return cpu, rss


def children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def code_env(code: Path) -> dict:
    """The environment that runs the command from checkout ``code`` (a before/after comparison)."""
    return {**os.environ, "PYTHONPATH": str(code)}


def run(args, out: Path) -> tuple[list[dict], float, int]:
    command = [sys.executable, "-m", "colonslam.cli", *(["--threads", str(args.threads)] if args.threads else []),
               "live", str(args.input), "--out", str(out), "--overwrite", "--port", "0", "--quiet",
               *(["--camera", str(args.camera)] if args.camera else []),
               *(["--crop", args.crop] if args.crop else []),
               *(["--as-fast-as-possible"] if args.as_fast_as_possible else []),
               *(["--speed", str(args.speed)] if args.speed != 1.0 else []),
               *[x for s in args.set for x in ("--set", s)], *[x for s in args.video_set for x in ("--video-set", s)]]
    shutil.rmtree(out, ignore_errors=True)  # the bench's own folder: never read the status left there before
    start = time.monotonic()
    log_path = out.parent / f"{out.name}.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(command, cwd=args.code, env=code_env(args.code), stdout=log, stderr=subprocess.STDOUT)
    samples, worker, status = [], None, None
    while True:
        worker = worker or next(iter(children(proc.pid)), None)
        status = _status(out)
        row = {"t": round(time.monotonic() - start, 1), "explorer": sample(proc.pid),
               "mapping": sample(worker) if worker else None, "decided": (status or {}).get("decided", 0),
               "published": (status or {}).get("published", 0), "video_t": (status or {}).get("video_t"),
               "load": round(os.getloadavg()[0], 2)}
        samples.append(row)
        if status and status.get("state") in ("finished", "failed") and (worker is None or sample(worker) is None):
            break
        if proc.poll() is not None:
            break
        time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(60)
    except subprocess.TimeoutExpired:
        proc.kill()
    if status is None or status.get("state") != "finished":
        print(log_path.read_text()[-3000:])
    return samples, time.monotonic() - start, proc.returncode


def _status(out: Path) -> dict | None:
    try:
        return json.loads((out / "live.json").read_text())
    except (OSError, ValueError):
        return None


def report(samples: list[dict], status: dict, wall: float) -> dict:
    lags = [d["lag_s"] for d in status["decisions"]]
    mapping = [s for s in samples if s["mapping"] and s["mapping"][1] > 0]  # 0: a process that has exited
    explorer = [s for s in samples if s["explorer"] and s["explorer"][1] > 0]
    first = next((s for s in mapping if s["decided"] >= 1), mapping[0] if mapping else None)
    last = mapping[-1] if mapping else None
    waiting = max((s["published"] - s["decided"] for s in samples), default=0)
    result = {
        "video_s": status["duration_s"], "wall_s": round(wall, 1), "submaps": status["decided"],
        "lag_s": {"median": quantile(lags, 0.5), "p95": quantile(lags, 0.95), "max": max(lags, default=None)},
        "frames": status.get("frames", {}), "most_waiting": waiting,
        "cpu_cores": {name: round((rows[-1][name][0] - rows[0][name][0]) / max(rows[-1]["t"] - rows[0]["t"], 1e-9), 2)
                      for name, rows in (("mapping", mapping), ("explorer", explorer)) if len(rows) > 1},
        "rss_mb": {"mapping_after_first_decision": first["mapping"][1] if first else None,
                   "mapping_end": last["mapping"][1] if last else None,
                   "mapping_max": max(s["mapping"][1] for s in mapping) if mapping else None,
                   "explorer_end": explorer[-1]["explorer"][1] if explorer else None},
        "cpu_s": {name: round(rows[-1][name][0] - rows[0][name][0], 1)
                  for name, rows in (("mapping", mapping), ("explorer", explorer)) if len(rows) > 1},
        "load_average": os.getloadavg(),
        "load_during": {"median": quantile([s["load"] for s in samples], 0.5),
                        "max": max(s["load"] for s in samples)},
    }
    r = result["rss_mb"]
    if r["mapping_after_first_decision"]:
        r["growth"] = round(r["mapping_end"] / r["mapping_after_first_decision"] - 1, 3)
    r.update(quarters(mapping, status["decided"]))
    return result


def quarters(mapping: list[dict], decided: int) -> dict:
    """Resident memory of the mapping process in the first and the last quarter of the decisions
    (medians: it swings by tens of MiB between samples), and its trend over the second half."""
    if decided < 8:
        return {}
    first = [s["mapping"][1] for s in mapping if 1 <= s["decided"] <= decided // 4]
    last = [s["mapping"][1] for s in mapping if s["decided"] > decided - decided // 4]
    half = [(s["decided"], s["mapping"][1]) for s in mapping if s["decided"] > decided // 2]
    if not first or not last or len(half) < 2:
        return {}
    x, y = zip(*half)
    mx, my = sum(x) / len(x), sum(y) / len(y)
    slope = sum((a - mx) * (b - my) for a, b in half) / max(sum((a - mx) ** 2 for a in x), 1e-9)
    q1, q4 = quantile(first, 0.5), quantile(last, 0.5)
    return {"first_quarter_median": round(q1, 1), "last_quarter_median": round(q4, 1),
            "quarter_growth": round(q4 / q1 - 1, 3), "second_half_mb_per_100_submaps": round(100 * slope, 1)}


def compare(out: Path, args) -> dict:
    """``colonslam run`` on the live run's submaps with its settings: are the decisions the same?"""
    offline = out.parent / f"{out.name}-offline-map"
    threads = args.threads or default_threads()  # the live run's (other counts sum floats in another order)
    command = [sys.executable, "-m", "colonslam.cli", "--threads", str(threads), "run", str(out / "sequence"),
               "--out", str(offline), "--overwrite", *[x for s in args.set for x in ("--set", s)]]
    subprocess.run(command, cwd=args.code, env=code_env(args.code), check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)

    def strip(decisions):
        return [{k: v for k, v in d.to_dict().items() if k not in ("elapsed_ms", "cpu_ms")} for d in decisions]

    live, run_ = load_map(out / "map"), load_map(offline)
    differ = [a["submap"] for a, b in zip(strip(live.decisions), strip(run_.decisions)) if a != b]
    return {"same_decisions": not differ and len(live.decisions) == len(run_.decisions), "differ": differ,
            "nodes": [len(live.nodes), len(run_.nodes)], "threads": threads}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--input", type=Path, help="video, frame folder or sequence")
    parser.add_argument("--camera", type=Path)
    parser.add_argument("--crop", metavar="X,Y,W,H", help="the front end's --crop (a side-by-side clip)")
    parser.add_argument("--simulate", metavar="PROFILE:SEED:SUBMAPS", help="render this simulated video first")
    parser.add_argument("--concat", nargs="+", type=Path, metavar="SEQUENCE",
                        help="replay these sequences back to back as one long exploration")
    parser.add_argument("--fps", type=float, default=25.0)
    parser.add_argument("--work", type=Path, default=REPO / "runs" / "live-bench")
    parser.add_argument("--threads", type=int, help="colonslam --threads per process (default: the command's)")
    parser.add_argument("--as-fast-as-possible", action="store_true")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="video seconds per second (below 1: a busy machine given the time an idle one would have)")
    parser.add_argument("--compare", action="store_true", help="also run `colonslam run` on the same submaps")
    parser.add_argument("--set", action="append", default=[], help="a loop option, as for colonslam run")
    parser.add_argument("--video-set", action="append", default=[], help="a front-end option")
    parser.add_argument("--code", type=Path, default=REPO,
                        help="run the command from this checkout (before/after comparisons; default: this one)")
    parser.add_argument("--tag", default="", help="appended to the run's folder and result names")
    args = parser.parse_args()
    configure_threads(args.threads)  # what the command's processes use, so the line below says it
    args.work.mkdir(parents=True, exist_ok=True)
    if args.simulate:
        args.input, args.camera = render(args.simulate, args.fps, args.work)
    if args.concat:
        args.input = concatenate(args.concat, args.work / f"long-{len(args.concat)}")
    if args.input is None:
        parser.error("give --input or --simulate")
    args.code, args.work = args.code.resolve(), args.work.resolve()  # the command runs in args.code
    args.input = args.input.resolve()
    args.camera = args.camera.resolve() if args.camera else None
    out = args.work / f"live-{args.input.parent.name if args.input.is_file() else args.input.name}{args.tag}"
    print(f"colonslam live {args.input} ({args.code}) on {machine_description()}", flush=True)
    samples, wall, code = run(args, out)
    status = _status(out)
    result = {"input": str(args.input), "returncode": code, **report(samples, status, wall), "samples": samples}
    if args.compare:
        result["compare"] = compare(out, args)
    (args.work / f"{out.name}.json").write_text(json.dumps(result, indent=1))
    lag, r = result["lag_s"], result["rss_mb"]
    fmt = lambda v: "–" if v is None or v != v else f"{v:.1f}"  # noqa: E731
    print(f"  {result['submaps']} submaps in {result['video_s']:.0f} s of video, {result['wall_s']:.0f} s wall "
          f"({status['state']}{': ' + status['error'] if status.get('error') else ''}); lag median "
          f"{fmt(lag['median'])} s, p95 {fmt(lag['p95'])} s, max {fmt(lag['max'])} s")
    print(f"  frames: {result['frames']}; most submaps waiting for the loop: {result['most_waiting']}")
    print(f"  CPU cores used: {result['cpu_cores']}, CPU seconds {result['cpu_s']}; RSS MiB: {r}; "
          f"1-min load average during the run: median {result['load_during']['median']}, "
          f"max {result['load_during']['max']}")
    if args.compare:
        print(f"  colonslam run on the same submaps: {result['compare']}")


if __name__ == "__main__":
    main()
