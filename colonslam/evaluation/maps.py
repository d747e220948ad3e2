"""Scoring saved maps against their labels: what ``colonslam evaluate MAP...`` reports.

The protocol is ``metrics.evaluate_nodes`` (docs/evaluation.md); this module finds each map's
labels, builds the per-map report (summary, outcome per submap, false localizations per node)
and writes the reports and the Fig. 3-style figures into a folder. ``map_and_score`` is the one
map-then-score step that ``colonslam run`` and every ``colonslam batch`` task share.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.io.atomic import atomic_write_text
from colonslam.io.labels import labels_for_map
from colonslam.io.model import CovisibilityLabels, Sequence
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import Decision, TopologicalMap, load_map
from colonslam.topo.slam import map_sequence


@dataclass
class MapScore:
    name: str  # the map folder's name
    tmap: TopologicalMap
    evaluation: Evaluation

    @property
    def false_localizations(self) -> dict[int, list[int]]:
        return self.evaluation.false_localizations(self.tmap.nodes)


def map_labels(tmap: TopologicalMap, map_dir: str | Path, labels_path: str | Path | None = None
               ) -> CovisibilityLabels:
    """``labels_path``, else the ``labels.txt`` of the sequence the map was built from (checked
    against the map: ``io.labels.labels_for_map``)."""
    map_file = Path(map_dir) / "map.json" if Path(map_dir).is_dir() else Path(map_dir)
    used = [s for members in tmap.nodes for s in members]
    return labels_for_map(map_file, tmap.sequence_root, used, labels_path)


def evaluation_report(tmap: TopologicalMap, evaluation: Evaluation) -> dict:
    return {"summary": evaluation.summary(), "outcome": {str(k): v for k, v in sorted(evaluation.outcome.items())},
            "false_localizations": {str(n): {"false": s, "members": tmap.nodes[n]}
                                    for n, s in evaluation.false_localizations(tmap.nodes).items()}}


@dataclass
class MappedSequence:
    """A sequence's new map and, when the sequence has labels, the map's evaluation against them."""

    tmap: TopologicalMap
    evaluation: Evaluation | None

    def report(self) -> dict | None:
        return None if self.evaluation is None else evaluation_report(self.tmap, self.evaluation)


def map_and_score(sequence: Sequence, config: SLAMConfig, scorer, matcher,
                  on_decision: Callable[[Decision], None] | None = None) -> MappedSequence:
    """Map ``sequence`` (``topo.slam.map_sequence``) and score it against its own labels, if any."""
    tmap = map_sequence(sequence, config, scorer, matcher, on_decision=on_decision)
    evaluation = evaluate_nodes(tmap.nodes, sequence.labels) if sequence.labels is not None else None
    return MappedSequence(tmap, evaluation)


def score_map(map_dir: str | Path, labels_path: str | Path | None = None) -> MapScore:
    tmap = load_map(map_dir)
    labels = map_labels(tmap, map_dir, labels_path)
    return MapScore(Path(map_dir).resolve().name, tmap, evaluate_nodes(tmap.nodes, labels))


def write_scores(scores: list[MapScore], out: str | Path) -> Path:
    """``out/evaluation.json`` (one report per map) and a figure per map (``fig3[_<map>].png``)."""
    from colonslam.evaluation.figures import plot_chain_and_graph

    out = Path(out)
    for score in scores:
        suffix = f"_{score.name}" if len(scores) > 1 else ""
        plot_chain_and_graph(score.tmap, out / f"fig3{suffix}.png", score.evaluation, title=score.name)
    reports = {score.name: evaluation_report(score.tmap, score.evaluation) for score in scores}
    atomic_write_text(out / "evaluation.json", json.dumps(reports, indent=1) + "\n")
    return out
