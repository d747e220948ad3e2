"""How often two settings of the loop decide differently on the same sequence (issue: CPU default vs paper).

Runs the full method on a sequence with two sets of options (by default the cpu profile and the
paper profile) and prints, per setting, the wall time, the LightGlue pairs matched and P / R /
F0.5 against the labels, then the share of identical decisions. A decision is compared by what
it means, not by node ids (which shift after the first disagreement): the set of earlier submaps
the submap was put with (empty for a new node).

    python bench/profiles_agree.py SEQ [--max-submaps 8] [--a profile=cpu] [--b profile=paper]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.io.sequence import read_sequence
from colonslam.topo.config import slam_config
from colonslam.topo.models import Models
from colonslam.topo.slam import ColonSLAM


def placed_with(decisions) -> list[frozenset[int]]:
    """Per submap, the earlier submaps of the node it joined (empty: it started a node)."""
    members: dict[int, set[int]] = {}
    out = []
    for d in decisions:
        out.append(frozenset() if d.new_node else frozenset(members.get(d.node, set())))
        members.setdefault(d.node, set()).add(d.submap)
    return out


def run(sequence, submaps, sets: list[str], cache_dir: str | None):
    config = slam_config(None, [*sets, *([f"cache_dir={cache_dir}"] if cache_dir else [])])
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequence")
    parser.add_argument("--a", action="append", default=None, metavar="KEY=VALUE", help="default: profile=cpu")
    parser.add_argument("--b", action="append", default=None, metavar="KEY=VALUE", help="default: profile=paper")
    parser.add_argument("--max-submaps", type=int, default=None)
    parser.add_argument("--cache", default=None, help="feature / descriptor cache folder")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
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
    a, b = (placed_with(r.map.decisions) for r in results)
    same = sum(x == y for x, y in zip(a, b))
    differ = [k for k, (x, y) in enumerate(zip(a, b)) if x != y]
    print(f"identical decisions: {same}/{len(a)} ({100 * same / len(a):.0f} %); differ at submaps {differ}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
