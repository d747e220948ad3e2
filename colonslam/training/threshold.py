"""th_sim chosen by running the SLAM loop itself on validation sequences, as it will run for users.

A threshold applied to pair scores, or to an emulation of the loop without the topological prior,
is an operating point nobody measured: decisions feed back into later search windows, and the
prior changes which nodes compete. So calibration sweeps th_sim through the real loop
(``evaluation.sweep``: the same ``map_sequence`` as ``colonslam run``), with the mode and prior the
threshold is for, pools the TP/FP/FN of all validation sequences at each threshold, and keeps:

- with a ``precision_floor``: the threshold of highest recall whose pooled precision reaches the
  floor (the paper's operating point is P >= 0.90), falling back to the best F_beta when no
  threshold reaches it;
- otherwise the threshold of highest F_beta (beta 0.5 weighs precision: a false localization
  corrupts the map, a missed one only leaves a duplicate node).

Ties go to the higher threshold (the more cautious map). The result carries its provenance: the
mode, the prior, the sequences, the grid and the whole pooled curve.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence as Seq
from dataclasses import dataclass, field

import numpy as np

from colonslam.evaluation.sweep import SweepPoint, pooled, sweep_sequence
from colonslam.io.model import Keyframe, Sequence
from colonslam.topo.config import SLAMConfig


def calibration_grid() -> list[float]:
    """Fine everywhere and finer near 1, where the softmax of a trained head puts its scores."""
    coarse = np.round(np.arange(0.05, 0.9, 0.025), 4)
    fine = 1.0 - np.round(np.geomspace(0.1, 0.0005, 24), 6)
    return sorted({float(t) for t in np.concatenate([coarse, fine])})


@dataclass
class PrecomputedScorer:
    """A PlaceScorer whose descriptors were computed already (from cached trunk activations during
    training): the loop asks for keyframes' descriptors by image path."""

    descriptors: dict[str, np.ndarray]
    similarity_fn: object  # (query (Q, D), map (R, D)) -> (Q, R)
    threshold: float = 0.5
    name: str = "precomputed"

    def describe(self, keyframes: Seq[Keyframe]) -> np.ndarray:
        return np.stack([self.descriptors[str(kf.image_path)] for kf in keyframes]).astype(np.float32)

    def similarity(self, query: np.ndarray, reference: np.ndarray) -> np.ndarray:
        return np.asarray(self.similarity_fn(np.atleast_2d(query), np.atleast_2d(reference)), np.float32)


@dataclass
class LoopCalibration:
    threshold: float
    precision: float
    recall: float
    f_beta: float
    provenance: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"threshold": self.threshold, "precision": self.precision, "recall": self.recall,
                "f_beta": self.f_beta, **self.provenance}


def _f_beta(p: float, r: float, beta: float) -> float:
    if math.isnan(p) or math.isnan(r) or p + r == 0:
        return 0.0
    return (1 + beta ** 2) * p * r / (beta ** 2 * p + r)


def choose_threshold(curve: list[SweepPoint], beta: float = 0.5, precision_floor: float | None = None
                     ) -> tuple[SweepPoint, str]:
    """The operating point of a pooled curve, by the rule in the module docstring."""
    if not curve:
        raise ValueError("an empty precision/recall curve")
    ranked = sorted(curve, key=lambda pt: -pt.threshold)  # max() keeps the first: the highest threshold
    if precision_floor is not None:
        ok = [pt for pt in ranked if not math.isnan(pt.precision) and pt.precision >= precision_floor
              and not math.isnan(pt.recall) and pt.recall > 0]
        if ok:
            return max(ok, key=lambda pt: pt.recall), f"max recall with precision >= {precision_floor}"
    best = max(ranked, key=lambda pt: _f_beta(pt.precision, pt.recall, beta))
    return best, f"max F{beta:g}" + (f" (no threshold reached precision {precision_floor})"
                                     if precision_floor is not None else "")


def calibrate_in_loop(sequences: Seq[Sequence], scorer, base: SLAMConfig, *, thresholds: list[float] | None = None,
                      beta: float = 0.5, precision_floor: float | None = None, matcher=None) -> LoopCalibration:
    """Sweep th_sim through the real loop on labelled ``sequences`` and pick the operating point."""
    thresholds = thresholds or calibration_grid()
    base = dataclasses.replace(base, th_sim=None)
    curves = {f"{i}:{s.name}": sweep_sequence(s, base, scorer, matcher, thresholds) for i, s in enumerate(sequences)}
    curve = pooled(curves)
    point, rule = choose_threshold(curve, beta, precision_floor)
    provenance = {
        "method": "th_sim sweep of the SLAM loop (colonslam.evaluation.sweep), TP/FP/FN pooled over sequences",
        "mode": base.mode, "prior": base.prior, "m": base.m, "rule": rule, "beta": beta,
        "precision_floor": precision_floor, "sequences": [str(s.root) for s in sequences],
        "curve": [[pt.threshold, _nan_none(pt.precision), _nan_none(pt.recall)] for pt in curve],
    }
    return LoopCalibration(point.threshold, point.precision, point.recall,
                           _f_beta(point.precision, point.recall, beta), provenance)


def _nan_none(x: float) -> float | None:
    return None if math.isnan(x) else round(float(x), 4)
