"""Score calibration of L: one temperature on its logits, fitted on the validation pairs.

Cross-entropy on hardest negatives makes the head over-confident: many pairs of neighbouring
places get P(same) within 1e-4 of 1, where a threshold grid cannot tell them apart and the loop's
mean of the top-3 similarities of a submap is decided by which scores saturate first. Dividing the
logits by a temperature T (chosen to minimise the validation negative log-likelihood, as in Guo et
al. 2017, "On calibration of modern neural networks") keeps the order of every pair and spreads
the scores. T is folded into the head's last layer, so the checkpoint format and the scorer are
unchanged; the checkpoint's info records T and the likelihoods it was chosen from.

It is off by default (``--set temperature=true``): th_sim is calibrated in the loop anyway, and on
a validation colon a fitted T of 3.0 lowered the loop's best F0.5 from 0.38 to 0.33 (the top-3
mean of tempered scores weighs a submap's weaker keyframes more).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


def temperature_grid() -> np.ndarray:
    return np.geomspace(0.25, 64.0, 97)


def weighted_nll(margins: np.ndarray, targets: np.ndarray, weights: np.ndarray, temperature: float) -> float:
    """Mean weighted cross-entropy of P(same) = sigmoid(margin / T) against 0/1 targets."""
    z = np.asarray(margins, np.float64) / temperature
    # -log sigmoid(z) = softplus(-z); -log(1 - sigmoid(z)) = softplus(z)
    loss = np.where(np.asarray(targets) > 0, np.logaddexp(0.0, -z), np.logaddexp(0.0, z))
    w = np.asarray(weights, np.float64)
    return float((loss * w).sum() / max(w.sum(), 1e-12))


def fit_temperature(margins: np.ndarray, targets: np.ndarray, weights: np.ndarray | None = None,
                    grid: np.ndarray | None = None) -> tuple[float, dict]:
    """The grid temperature of lowest weighted NLL; ties go to the one nearest 1 (no change)."""
    weights = np.ones(len(margins)) if weights is None else weights
    grid = temperature_grid() if grid is None else np.asarray(grid, np.float64)
    nll = np.array([weighted_nll(margins, targets, weights, float(t)) for t in grid])
    best = np.flatnonzero(nll <= nll.min() + 1e-12)
    t = float(grid[best[np.argmin(np.abs(np.log(grid[best])))]])
    return t, {"temperature": t, "nll": float(nll.min()), "nll_at_1": weighted_nll(margins, targets, weights, 1.0),
               "pairs": len(margins)}


def fold_temperature(head: nn.Module, temperature: float) -> None:
    """Divide the head's logits by ``temperature`` for good (its last linear layer is scaled)."""
    last = head.layers[-1]
    with torch.no_grad():
        last.weight.div_(temperature)
        last.bias.div_(temperature)
