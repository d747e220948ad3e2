"""th_sim calibration runs the SLAM loop itself (prior and all), on a constructed sequence whose best
threshold is known, and the chosen threshold travels in the checkpoint with its provenance."""

import math
from pathlib import Path

import numpy as np
import pytest

from colonslam.evaluation.metrics import Evaluation
from colonslam.evaluation.sweep import SweepPoint
from colonslam.io.model import CovisibilityLabels, Keyframe, Sequence, Submap
from colonslam.topo.config import SLAMConfig
from colonslam.training.threshold import (
    PrecomputedScorer,
    calibrate_in_loop,
    choose_threshold,
)

# Places 1-3, 4-6, 7-9 (revisits two submaps back). Submap 8 has no earlier match, but a decoy at
# 0.6 inside its search window (submap 6) and one at 0.75 far behind it (submap 0, three hops
# away with m = 2). True matches score 0.8, 0.7 and 0.8.
SCORES = {(3, 1): 0.8, (6, 4): 0.7, (9, 7): 0.8, (8, 6): 0.6, (8, 0): 0.75}


def _sequence() -> Sequence:
    submaps = [Submap(id=s, name=str(s), keyframes=[Keyframe(image_path=Path(f"s{s}_k{k}.png"), frame=10 * s + k)
                                                    for k in range(3)]) for s in range(10)]
    return Sequence("constructed", Path("constructed"), submaps, labels=CovisibilityLabels([[1, 3], [4, 6], [7, 9]]))


def _scorer(sequence: Sequence) -> PrecomputedScorer:
    descriptors = {str(kf.image_path): np.array([s.id, k], np.float32)
                   for s in sequence.submaps for k, kf in enumerate(s.keyframes)}

    def table(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
        return np.array([[SCORES.get((int(q[0]), int(r[0])), 0.1) for r in reference] for q in query])

    return PrecomputedScorer(descriptors, table)


def test_calibration_finds_the_known_best_threshold_of_the_loop_with_its_prior():
    sequence = _sequence()
    result = calibrate_in_loop([sequence], _scorer(sequence), SLAMConfig(mode="network", prior=True, m=2))
    # every threshold in [0.6, 0.7) localizes 3, 6 and 9 correctly and leaves 8 alone; the highest
    # grid point there is chosen. An emulation without the prior would see the 0.75 decoy and
    # need th_sim >= 0.75, losing submap 6.
    assert 0.6 <= result.threshold < 0.7
    assert result.precision == 1.0 and result.recall == 1.0
    assert result.provenance["prior"] is True and result.provenance["m"] == 2
    assert result.provenance["mode"] == "network"
    without_prior = calibrate_in_loop([sequence], _scorer(sequence), SLAMConfig(mode="network", prior=False))
    assert without_prior.threshold >= 0.75 and without_prior.recall < 1.0


def _point(threshold: float, tp: int, fp: int, fn: int) -> SweepPoint:
    outcome = {i: "TP" for i in range(tp)} | {100 + i: "FP" for i in range(fp)} | {200 + i: "FN" for i in range(fn)}
    return SweepPoint(threshold, Evaluation(outcome))


def test_precision_floor_takes_the_most_recall_that_keeps_precision():
    curve = [_point(0.5, 8, 4, 0), _point(0.7, 6, 0, 2), _point(0.8, 5, 0, 3), _point(0.9, 1, 0, 7)]
    point, rule = choose_threshold(curve, precision_floor=0.9)
    assert point.threshold == 0.7 and "precision" in rule
    point, _ = choose_threshold([_point(0.5, 8, 4, 0), _point(0.9, 0, 0, 8)], precision_floor=0.95)
    assert point.threshold == 0.5  # nothing reaches the floor with recall: best F0.5 instead
    with pytest.raises(ValueError):
        choose_threshold([])
    assert math.isnan(_point(0.9, 0, 0, 3).precision)
