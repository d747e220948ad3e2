"""What an online split repair could gain, before building one: each node split perfectly.

    .venv/bin/python bench/split_ceiling.py MAP [MAP ...]

Each MAP is a map folder of a simulated sequence. Every node is split into the connected
components of its members' labelled covisibility (what a repair with perfect evidence would do),
and the maps are scored again with the same rule. It also prints, for the localizations the labels
call right (TP) and wrong (FP), the trigger that made them and the range of their score_L: a real
repair can only split on evidence the loop has, so if the wrong ones look like the right ones to
the trigger that admitted them, there is nothing to split on.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import networkx as nx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.evaluation.metrics import evaluate_nodes  # noqa: E402
from colonslam.io.sequence import read_sequence  # noqa: E402
from colonslam.topo.map import load_map  # noqa: E402


def split_by_labels(members: list[int], covisible) -> list[list[int]]:
    """The connected components of the members' covisibility, each in join order."""
    graph = nx.Graph()
    graph.add_nodes_from(members)
    graph.add_edges_from((a, b) for i, a in enumerate(members) for b in members[i + 1:] if covisible(a, b))
    return sorted((sorted(c, key=members.index) for c in nx.connected_components(graph)), key=lambda c: c[0])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("maps", nargs="+", help="map folders of simulated sequences")
    args = parser.parse_args(argv)
    pooled = {"as built": [0, 0, 0], "split perfectly": [0, 0, 0]}
    scores: dict[tuple[str, str], list[float]] = defaultdict(list)
    print("| map | nodes | P / R as built | nodes split | P / R split perfectly |\n|---|---:|---:|---:|---:|")
    for folder in args.maps:
        tmap = load_map(folder)
        if tmap.sequence_root is None:
            print(f"error: {folder}: the map does not name its sequence", file=sys.stderr)
            return 2
        sequence = read_sequence(tmap.sequence_root)
        labels = sequence.labels
        if labels is None:
            print(f"error: {folder}: its sequence has no labels", file=sys.stderr)
            return 2
        split = [part for members in tmap.nodes for part in split_by_labels(members, labels.covisible)]
        built, repaired = evaluate_nodes(tmap.nodes, labels), evaluate_nodes(split, labels)
        for key, e in (("as built", built), ("split perfectly", repaired)):
            pooled[key] = [pooled[key][0] + e.tp, pooled[key][1] + e.fp, pooled[key][2] + e.fn]
        for d in tmap.decisions:
            outcome = built.outcome.get(d.submap)
            if outcome in ("TP", "FP") and d.score_l is not None:
                scores[(outcome, d.trigger)].append(d.score_l)
        print(f"| {sequence.name} | {len(tmap.nodes)} | {built.precision:.2f} / {built.recall:.2f} | "
              f"{len(split)} | {repaired.precision:.2f} / {repaired.recall:.2f} |")
    for key, (tp, fp, fn) in pooled.items():
        print(f"pooled, {key}: TP {tp} FP {fp} FN {fn}, P {tp / max(tp + fp, 1):.2f} R {tp / max(tp + fn, 1):.2f}")
    for (outcome, trigger), values in sorted(scores.items()):
        print(f"{outcome} by {trigger}: {len(values)}, score_L {min(values):.3f}-{max(values):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
