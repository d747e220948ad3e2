"""How often two settings of the loop decide differently on the same sequence (the CPU default against the paper's).

Runs the full method on a sequence with two sets of options (by default the cpu profile and the
paper profile) and prints, per setting, the wall time, the LightGlue pairs matched and P / R /
F0.5 against the labels, then the share of identical decisions. A decision is compared by what
it means, not by node ids (which shift after the first disagreement): the set of earlier submaps
the submap was put with (empty for a new node).

    python bench/profiles_agree.py SEQ [--max-submaps 8] [--a profile=cpu] [--b profile=paper]

Two maps already built on one sequence (say with and without a budget) are compared the same
way, with each map's per-submap loop time (median, p95) from its decisions:

    python bench/profiles_agree.py --maps MAP_A MAP_B
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.evaluation.diagnosis import placed_with
from colonslam.evaluation.maps import score_map
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.io.sequence import read_sequence
from colonslam.topo.models import Models
from colonslam.topo.settings import resolve_settings
from colonslam.topo.slam import ColonSLAM


def run(sequence, submaps, sets: list[str], cache_dir: str | None):
    config = resolve_settings(None, [*sets, *([f"cache_dir={cache_dir}"] if cache_dir else [])])
    models = Models(config)
    scorer, matcher = models.for_config(config)
    slam = ColonSLAM(config, scorer, matcher)
    start = time.perf_counter()
    for submap in submaps:  # one line per decision, so a run stopped early still compares its prefix
        d = slam.process(submap)
        print(f"  submap {d.submap}: node {d.node}{' (new)' if d.new_node else ''} by {d.trigger}, "
              f"{d.elapsed_ms / 1000:.1f} s", flush=True)
    seconds = time.perf_counter() - start
    summary = evaluate_nodes(slam.map.nodes, sequence.labels).summary() if sequence.labels is not None else None
    return slam, seconds, getattr(matcher, "pairs_matched", 0), models.describe(config), summary


def agreement(a, b) -> str:
    a, b = placed_with(a), placed_with(b)
    same = sum(x == y for x, y in zip(a, b))
    differ = [k for k, (x, y) in enumerate(zip(a, b)) if x != y]
    return f"identical decisions: {same}/{len(a)} ({100 * same / len(a):.0f} %); differ at submaps {differ}"


def compare_maps(paths: list[str]) -> int:
    scores = [score_map(p) for p in paths]
    for name, score in zip("ab", scores):
        s = score.evaluation.summary()
        seconds = np.array([d.elapsed_ms or 0.0 for d in score.tmap.decisions]) / 1000
        print(f"{name} {score.tmap.sequence_root.name}/{score.name}: {len(score.tmap.nodes)} nodes; "
              f"P {s['precision']:.3f} R {s['recall']:.3f} F0.5 {s['f05']:.3f} "
              f"(TP {s['TP']}, FP {s['FP']}, TN {s['TN']}, FN {s['FN']}); loop per submap median "
              f"{np.median(seconds):.2f} s, p95 {np.percentile(seconds, 95):.2f} s, total {seconds.sum():.0f} s")
    print(agreement(*(s.tmap.decisions for s in scores)))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequence", nargs="?")
    parser.add_argument("--maps", nargs=2, metavar="MAP", help="compare two saved maps instead of running")
    parser.add_argument("--a", action="append", default=None, metavar="KEY=VALUE", help="default: profile=cpu")
    parser.add_argument("--b", action="append", default=None, metavar="KEY=VALUE", help="default: profile=paper")
    parser.add_argument("--max-submaps", type=int, default=None)
    parser.add_argument("--cache", default=None, help="feature / descriptor cache folder")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.maps:
        return compare_maps(args.maps)
    if args.sequence is None:
        parser.error("give a sequence, or --maps MAP_A MAP_B")
    import os

    import torch

    torch.set_num_threads(args.threads)
    sequence = read_sequence(args.sequence)
    submaps = sequence.submaps[: args.max_submaps]
    if args.max_submaps and sequence.labels is not None:  # labels of the prefix only
        keep = set(range(len(submaps)))
        sequence = dataclasses.replace(sequence, labels=dataclasses.replace(
            sequence.labels, places=[[s for s in p if s in keep] for p in sequence.labels.places]))
    print(f"{sequence.name}: {len(submaps)} submaps; load {os.getloadavg()[0]:.1f}", flush=True)
    results = []
    for name, sets in (("a", args.a or ["profile=cpu"]), ("b", args.b or ["profile=paper"])):
        slam, seconds, pairs, line, s = run(sequence, submaps, sets, args.cache)
        results.append(slam)
        score = "" if s is None else (f"; P {s['precision']:.3f} R {s['recall']:.3f} F0.5 {s['f05']:.3f} "
                                      f"(TP {s['TP']}, FP {s['FP']}, TN {s['TN']}, FN {s['FN']})")
        print(f"{name} {' '.join(sets)}: {seconds:.0f} s, {seconds / len(submaps):.1f} s per submap, "
              f"{pairs} LightGlue pairs, {len(slam.map.nodes)} nodes{score}\n   {line}", flush=True)
    print(agreement(*(r.map.decisions for r in results)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
