"""Precision/recall as th_sim varies: the whole loop re-run per threshold (decisions feed back
into later windows, so a threshold cannot be applied after the fact). Similarity blocks and
match counts are shared between the runs of one sequence, which makes a sweep cheap.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colonslam.config import apply_overrides
from colonslam.errors import SequenceError
from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.io.atomic import atomic_write_text
from colonslam.io.model import Sequence
from colonslam.topo.config import SLAMConfig
from colonslam.topo.slam import map_sequence
from colonslam.topo.store import MatchMemo, SimilarityMemo


@dataclass
class SweepPoint:
    threshold: float
    evaluation: Evaluation

    @property
    def precision(self) -> float:
        return self.evaluation.precision

    @property
    def recall(self) -> float:
        return self.evaluation.recall


def default_thresholds(calibrated: float | None = None) -> list[float]:
    """Coarse over [0.05, 0.9], fine near 1 where a calibrated network's threshold usually sits."""
    grid = list(np.round(np.linspace(0.05, 0.9, 18), 4)) + [0.925, 0.95, 0.97, 0.98, 0.99, 0.995, 0.999]
    if calibrated is not None:
        grid.append(round(float(calibrated), 6))
    return sorted(set(float(t) for t in grid))


def sweep_sequence(sequence: Sequence, base: SLAMConfig, scorer, matcher=None,
                   thresholds: list[float] | None = None,
                   on_point: Callable[[SweepPoint], None] | None = None) -> list[SweepPoint]:
    if sequence.labels is None:
        raise SequenceError(sequence.root / "labels.txt", "a precision/recall sweep needs ground-truth labels")
    if base.mode == "lightglue":
        raise SequenceError(None, "th_sim sweeps need a mode that uses a place scorer (not 'lightglue')")
    thresholds = thresholds or default_thresholds(getattr(scorer, "threshold", None))
    memo, match_memo = SimilarityMemo(), MatchMemo()
    points = []
    for threshold in thresholds:
        config = dataclasses.replace(base, th_sim=float(threshold))
        tmap = map_sequence(sequence, config, scorer, matcher, memo=memo, match_memo=match_memo)
        point = SweepPoint(float(threshold), evaluate_nodes(tmap.nodes, sequence.labels))
        points.append(point)
        if on_point is not None:
            on_point(point)
    return points


def pooled(curves: dict[str, list[SweepPoint]]) -> list[SweepPoint]:
    """Counts summed over sequences at each threshold (micro-average)."""
    by_threshold: dict[float, Evaluation] = {}
    for name, points in curves.items():
        for point in points:
            merged = by_threshold.setdefault(point.threshold, Evaluation())
            for submap, outcome in point.evaluation.outcome.items():
                merged.outcome[(name, submap)] = outcome
    return [SweepPoint(t, e) for t, e in sorted(by_threshold.items())]


@dataclass
class Sweep:
    """PR curves over th_sim, one per mode (pooled over the sequences), and every point's counts."""

    curves: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)  # (th, P, R)
    marks: dict[str, float] = field(default_factory=dict)  # the threshold each curve runs at by default
    table: list[list] = field(default_factory=list)  # method, sequence, th_sim, TP, FP, FN, P, R


def sweep_modes(sequences: list[Sequence], base: SLAMConfig, modes: list[str], models) -> Sweep:
    """``colonslam evaluate --sweep``: each mode's curve over the default thresholds."""
    result = Sweep()
    for mode in modes:
        config = apply_overrides(base, {"mode": mode}, source="--sweep-modes")
        scorer, matcher = models.for_config(config)
        per_sequence = {}
        for sequence in sequences:
            points = sweep_sequence(sequence, dataclasses.replace(config, th_sim=None), scorer, matcher)
            per_sequence[sequence.name] = points
            result.table += [[config.label(), sequence.name, p.threshold, p.evaluation.tp, p.evaluation.fp,
                              p.evaluation.fn, p.precision, p.recall] for p in points]
        points = pooled(per_sequence) if len(sequences) > 1 else next(iter(per_sequence.values()))
        label = f"{config.label()} ({'all sequences' if len(sequences) > 1 else sequences[0].name})"
        result.curves[label] = [(p.threshold, p.precision, p.recall) for p in points]
        result.marks[label] = config.th_sim if config.th_sim is not None else scorer.threshold
    return result


def sweep_into(out: str | Path, sequences: list[Sequence], base: SLAMConfig, modes: list[str], models
               ) -> tuple[Path, Path]:
    """``sweep_modes`` written to ``out/pr_sweep.png`` and ``out/pr_sweep.csv``."""
    from colonslam.evaluation.figures import plot_pr_curves

    out = Path(out)
    result = sweep_modes(sequences, base, modes, models)
    plot_pr_curves(result.curves, out / "pr_sweep.png", result.marks)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["method", "sequence", "th_sim", "TP", "FP", "FN", "precision", "recall"])
    writer.writerows(result.table)
    atomic_write_text(out / "pr_sweep.csv", buffer.getvalue())
    return out / "pr_sweep.png", out / "pr_sweep.csv"
