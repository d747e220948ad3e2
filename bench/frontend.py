"""The video front end on simulated videos: speed per stage, boundaries, poses, points, and the map it feeds.

For each simulated video (``colonslam simulate-video`` folders; one is rendered when none is given)
this runs ``colonslam video`` with the video's camera and prints:

1. speed: seconds per stage (decode, triage, features, tracking, pair matching, COLMAP mapping,
   writing), the total as a multiple of the video's duration (target: <= 3x real time on 2 cores),
   the process's CPU seconds (all threads) likewise, and the machine load during the run: on a
   shared machine the wall time measures the neighbours too, the CPU time much less so;
2. segmentation: boundary precision / recall within +-1 s of the simulated SLAM's tracking losses
   (targets 0.8 / 0.9), submaps, keyframes per submap, seconds per submap, triage counts;
3. geometry: posed submaps, median ATE after Sim(3) alignment relative to the submap's extent
   (target <= 5 %), median point-to-wall distance after the same alignment (target <= 2 mm);
4. with ``--slam``: precision / recall of ``colonslam run`` (full method, XFeat + LighterGlue, 6 pairs
   per submap as in ``make demo``) on the front end's submaps, against labels derived from the wall
   their keyframes saw (as the simulator labels its own submaps), beside the same run on the
   simulated SLAM's own sequence of the same exploration; each with its ceiling, the same loop and
   metric with a perfect localizer (the ground truth as L and as LightGlue).

    .venv/bin/python bench/frontend.py --video runs/sim_video [...] [--slam] [--set tracking.max_keypoints=256]
    .venv/bin/python bench/frontend.py --simulate demo:901:12 --fps 25 --slam    # renders into --work first

Seeds 900-999 are kept for measurement and never used to tune the front end.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.config import load_config
from colonslam.evaluation.tables import machine_description
from colonslam.frontend.config import FrontendConfig
from colonslam.frontend.evaluation import (
    WallDistance,
    boundary_score,
    predicted_gaps,
    submap_accuracy,
    summarize,
)
from colonslam.frontend.pipeline import completed_frontend, run_frontend
from colonslam.io.sequence import read_sequence
from colonslam.sim.video import read_video_truth, video_path


def render(spec: str, fps: float, work: Path) -> Path:
    from colonslam.sim.profiles import profile_config
    from colonslam.sim.sequences import with_submaps
    from colonslam.sim.video import VideoConfig, simulate_video

    profile, seed, submaps = spec.split(":")
    out = work / f"video-{profile}-{seed}-{submaps}-{fps:g}fps"
    if not (out / "ground_truth").is_dir():
        print(f"rendering {spec} at {fps:g} fps into {out} ...", flush=True)
        simulate_video(out, with_submaps(profile_config(profile), int(submaps)), int(seed),
                       VideoConfig(fps=fps, format="mp4"), overwrite=True)
    return out


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.1f} (1 min) / {five:.1f} (5 min) on {os.cpu_count()} cores"


def slam_config():
    from colonslam.topo.config import SLAMConfig

    return load_config(SLAMConfig(), None, ["matcher=\"xfeat+lighterglue\"", "lg_max_pairs=6"], table="slam")


def slam_nodes(sequence) -> list[list[int]]:
    """The nodes ``colonslam run`` (full method, as in make demo) builds on ``sequence``."""
    from colonslam.topo.models import Models
    from colonslam.topo.slam import ColonSLAM

    config = slam_config()
    scorer, matcher = Models(config).for_config(config)
    slam = ColonSLAM(config, scorer, matcher)
    for submap in sequence.submaps:
        slam.process(submap)
    return slam.map.nodes


def ceiling_scores(sequence, labels, knowledge=None) -> dict:
    """The same loop and metric with a perfect localizer (the ground truth as L and as LightGlue)."""
    from colonslam.evaluation.oracle import CeilingVariant, ceiling

    full = CeilingVariant("full", "full", True)
    row = ceiling(dataclasses.replace(sequence, labels=labels), slam_config(), variants=[full],
                  knowledge=knowledge).rows[0]
    return {**row.evaluation.summary(), "th_sim": row.th_sim, "nodes": row.nodes}


def bench_video(video: Path, config: FrontendConfig, work: Path, slam: bool, reuse: bool = False) -> dict:
    truth = read_video_truth(video)
    config = dataclasses.replace(config, source=dataclasses.replace(config.source, fps=truth["fps"]))
    out = work / f"frontend-{video.name}"
    before = load()
    start, cpu = time.perf_counter(), time.process_time()
    report = completed_frontend(video_path(video), out, config, camera=video / "camera.json") if reuse else None
    if report is not None:  # the same video and settings ran before: its own timings, not this process's
        print(f"reusing {out} (same video and settings; speed figures are that run's)", flush=True)
        seconds, cpu = report["seconds"], report.get("cpu_seconds", float("nan"))
        before, _, after = report.get("load", "load not recorded").partition(" -> ")
    else:
        report = run_frontend(video_path(video), out, config, camera=video / "camera.json", overwrite=True,
                              restart=True).report
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
        after = load()
        report["cpu_seconds"], report["load"] = cpu, f"{before} -> {after}"
        (out / "frontend.json").write_text(json.dumps(report, indent=1) + "\n")  # the bench's own record
        before, after = report["load"].split(" -> ")
    duration = report["duration_s"]
    spans = [(s["t_start"], s["t_end"]) for s in report["submaps"]]
    true_gaps = [(b["t_start"], b["t_end"]) for b in truth["boundaries"]]
    score = boundary_score(predicted_gaps(spans), true_gaps)
    # The same without the deliberate cuts of long stretches (``max_keyframes``): only where tracking was lost.
    lost_gaps = [g for g, s in zip(predicted_gaps(spans), report["submaps"]) if s.get("end") != "split"]
    lost_score = boundary_score(lost_gaps, true_gaps)
    sequence = read_sequence(out)
    accuracy = submap_accuracy(sequence, truth, WallDistance(truth))
    row = {"video": video.name, "duration_s": duration, "frames": report["frames"]["input"], "seconds": seconds,
           "realtime_factor": seconds / duration, "cpu_seconds": cpu, "cpu_factor": cpu / duration,
           "timings": report["timings"], "load_before": before,
           "load_after": after, "boundary_precision": score.precision, "boundary_recall": score.recall,
           "boundaries": f"{score.matched} matched / {score.predicted} predicted / {score.true} true",
           "loss_boundary_precision": lost_score.precision, "loss_boundary_recall": lost_score.recall,
           "loss_boundaries": f"{lost_score.matched} matched / {lost_score.predicted} predicted / {lost_score.true} true",
           "submaps": len(report["submaps"]), "posed": sum(s["posed"] for s in report["submaps"]),
           "keyframes_per_submap": summarize([s["keyframes"] for s in report["submaps"]]),
           "seconds_per_submap": summarize([b - a for a, b in spans]),
           "ate_relative": summarize([a.ate_relative for a in accuracy]),
           "point_error_mm": summarize([a.point_error_mm for a in accuracy]),
           "skipped": {k: v for k, v in report["frames"]["skipped"].items() if v},
           "short_runs": len(report["short_runs"])}
    if slam:
        from colonslam.evaluation.metrics import evaluate_nodes
        from colonslam.frontend.groundtruth import frontend_truth

        own = frontend_truth(truth, sequence)  # labels from the wall the front end's keyframes saw
        simulated = read_sequence(video / "sequence")
        row["frontend_places"] = own.places.statistics.to_dict()
        row["slam_frontend"] = evaluate_nodes(slam_nodes(sequence), own.labels).summary()
        row["ceiling_frontend"] = ceiling_scores(sequence, own.labels, own.knowledge)
        row["slam_simulated"] = evaluate_nodes(slam_nodes(simulated), simulated.labels).summary()
        row["ceiling_simulated"] = ceiling_scores(simulated, simulated.labels)
    return row


def fmt(summary: dict, scale: float = 1.0, unit: str = "") -> str:
    if not summary.get("n"):
        return "-"
    return f"median {summary['median'] * scale:.3g}{unit} (p90 {summary['p90'] * scale:.3g}{unit}, n={summary['n']})"


def print_row(row: dict) -> None:
    print(f"\n== {row['video']}: {row['frames']} frames, {row['duration_s']:.1f} s of video")
    t = row["timings"]
    total = sum(t.values())
    print(f"speed     wall {row['seconds']:.1f} s = {row['realtime_factor']:.2f}x real time   ({row['load_before']} -> "
          f"{row['load_after']})")
    print(f"          CPU {row['cpu_seconds']:.1f} s = {row['cpu_factor']:.2f}x real time (all threads; what an idle "
          f"machine's wall time cannot exceed with one torch thread)")
    print("  stages  " + ", ".join(f"{k} {v:.1f} s ({100 * v / max(total, 1e-9):.0f}%)" for k, v in t.items()))
    print(f"segments  boundaries P {row['boundary_precision']:.3f}  R {row['boundary_recall']:.3f}  "
          f"({row['boundaries']}); {row['submaps']} submaps, {row['short_runs']} short runs dropped")
    print(f"  where tracking was lost (no splits of long stretches): P {row['loss_boundary_precision']:.3f}  "
          f"R {row['loss_boundary_recall']:.3f}  ({row['loss_boundaries']})")
    print(f"  keyframes per submap {fmt(row['keyframes_per_submap'])}; seconds per submap "
          f"{fmt(row['seconds_per_submap'])}")
    print(f"  skipped {row['skipped']}")
    print(f"geometry  {row['posed']}/{row['submaps']} submaps posed; ATE/extent {fmt(row['ate_relative'], 100, '%')}; "
          f"point-to-wall {fmt(row['point_error_mm'], 1, ' mm')}")
    if "slam_frontend" in row:
        p = row["frontend_places"]
        print(f"places    of the front end's submaps (from the wall their keyframes saw): {p['places']} places "
              f"seen by {p['submaps_in_places']} submaps, {p['local_revisits']} local and {p['long_term_revisits']} "
              f"long-term revisits")
        for key, name in (("frontend", "front end's submaps"), ("simulated", "simulated SLAM's submaps")):
            for kind, what in (("slam", "colonslam run"), ("ceiling", "perfect localizer")):
                s = row[f"{kind}_{key}"]
                print(f"map       {what:17s} on the {name}: P {s['precision']:.3f}  R {s['recall']:.3f}  "
                      f"F0.5 {s['f05']:.3f} (TP {s['TP']}, FP {s['FP']}, TN {s['TN']}, FN {s['FN']})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--video", nargs="*", default=[], help="simulate-video output folders")
    parser.add_argument("--simulate", nargs="*", default=[], metavar="PROFILE:SEED:SUBMAPS")
    parser.add_argument("--fps", type=float, default=25.0, help="frame rate of rendered videos")
    parser.add_argument("--work", default=str(REPO / "runs" / "bench-frontend"))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--slam", action="store_true", help="also build maps and score them")
    parser.add_argument("--config", help="front-end TOML")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--json", help="also write the rows here")
    parser.add_argument("--reuse", action="store_true",
                        help="score an earlier front-end run in --work of the same video and settings instead of "
                             "running it again (e.g. to add --slam)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    videos = [Path(v) for v in args.video] + [render(s, args.fps, work) for s in args.simulate]
    if not videos:
        videos = [render("demo:900:8", args.fps, work)]
    config = load_config(FrontendConfig(), args.config, args.set, table="video")
    print(f"video front end on {machine_description()}; {load()}")
    print(f"settings: stride {config.source.stride or 'auto'} (process {config.source.process_fps:g} fps), "
          f"{config.tracking.matcher} {config.tracking.max_keypoints} keypoints at {config.tracking.resize} px, "
          f"window {config.reconstruction.window}")
    rows = []
    for video in videos:
        row = bench_video(video, config, work, args.slam, args.reuse)
        print_row(row)
        rows.append(row)
    if len(rows) > 1:
        print(f"\nall videos: real-time factor {np.mean([r['realtime_factor'] for r in rows]):.2f}x (mean); boundary "
              f"P {np.mean([r['boundary_precision'] for r in rows]):.3f} R {np.mean([r['boundary_recall'] for r in rows]):.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
