"""Score calibration (one logit temperature), head-only training and the training time budget."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from colonslam.features.network import PlaceMLP
from colonslam.training.temperature import (
    fit_temperature,
    fold_temperature,
    weighted_nll,
)


def test_fitted_temperature_recovers_the_one_that_generated_the_labels():
    rng = np.random.default_rng(0)
    true_margin = rng.normal(0.0, 3.0, 8_000)
    targets = (rng.random(len(true_margin)) < 1 / (1 + np.exp(-true_margin))).astype(int)
    # an over-confident model: its margins are 4x the calibrated ones
    t, info = fit_temperature(4.0 * true_margin, targets)
    assert 3.4 < t < 4.7, t
    assert info["nll"] < info["nll_at_1"]
    # a calibrated model keeps T near 1
    t1, _ = fit_temperature(true_margin, targets)
    assert 0.85 < t1 < 1.15


def test_weights_decide_which_pairs_count():
    margins = np.array([5.0, 5.0])
    targets = np.array([1, 0])
    assert weighted_nll(margins, targets, np.array([1.0, 0.0]), 1.0) == pytest.approx(np.log1p(np.exp(-5.0)))
    assert weighted_nll(margins, targets, np.array([0.0, 1.0]), 1.0) == pytest.approx(np.log1p(np.exp(5.0)))


def test_folding_divides_the_margin_and_keeps_the_order():
    torch.manual_seed(0)
    head = PlaceMLP((16, 8, 2))
    q, r = torch.nn.functional.normalize(torch.randn(5, 16), dim=-1), torch.nn.functional.normalize(
        torch.randn(7, 16), dim=-1)
    with torch.no_grad():
        before = head(q[:, None] - r[None])
        p_before = head.same_probability(q, r)
    fold_temperature(head, 2.5)
    with torch.no_grad():
        after = head(q[:, None] - r[None])
        p_after = head.same_probability(q, r)
    margin = lambda x: x[..., 1] - x[..., 0]
    assert torch.allclose(margin(after), margin(before) / 2.5, atol=1e-5)
    order = lambda p: torch.argsort(p.flatten())
    assert torch.equal(order(p_before), order(p_after))
    assert (p_after - 0.5).abs().max() < (p_before - 0.5).abs().max()  # scores moved away from 0 and 1
