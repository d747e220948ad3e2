"""Self-supervised pairs come from the SLAM structure only: within-submap positives, cross-exploration
(or far-in-time) negatives; the CLI fine-tunes a checkpoint on unlabelled sequences end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from colonslam.training.selfsup import (
    Structure,
    mined_pair_errors,
    structural_masks,
    within_vs_cross_auc,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _structure() -> Structure:
    # exploration 0: submaps 0, 1, 2 (4 keyframes each, 10 s apart); exploration 1: submaps 3, 4
    submap = np.repeat([0, 1, 2, 3, 4], 4)
    index = np.tile(np.arange(4), 5)
    exploration = np.array([0] * 12 + [1] * 8)
    time = np.concatenate([np.repeat([0.0, 10.0, 300.0], 4) + np.tile(np.arange(4.0), 3),
                           np.repeat([0.0, 400.0], 4) + np.tile(np.arange(4.0), 2)])
    return Structure(submap, index, exploration, time)


def test_mining_yields_only_within_submap_positives_and_cross_exploration_negatives():
    s = _structure()
    m = structural_masks(s, window=2)
    i, j = np.nonzero(m.positives)
    assert len(i) and np.all(s.submap[i] == s.submap[j]) and np.all(np.abs(s.index[i] - s.index[j]) <= 2)
    assert not m.positives[0, 3]  # same submap, 3 apart: neither
    assert not m.negatives[0, 3] and not m.positives[np.arange(20), np.arange(20)].any()
    i, j = np.nonzero(m.negatives)
    assert len(i) == 2 * 12 * 8 and np.all(s.exploration[i] != s.exploration[j])
    # far in time within one exploration: other submaps at least far_seconds apart, never the same submap
    far = structural_masks(s, window=2, far_seconds=120)
    extra = far.negatives & ~m.negatives
    i, j = np.nonzero(extra)
    assert len(i) and np.all(s.exploration[i] == s.exploration[j]) and np.all(s.submap[i] != s.submap[j])
    assert np.all(np.abs(s.time[i] - s.time[j]) >= 120)
    assert not far.negatives[0, 4]  # submaps 0 and 1 are 10 s apart: could be the same place
    s.time[:] = np.nan  # no times: the far rule adds nothing
    assert np.array_equal(structural_masks(s, 2, far_seconds=120).negatives, m.negatives)


def test_mined_pair_errors_against_a_truth_and_the_transfer_auc():
    s = _structure()
    m = structural_masks(s, window=2, far_seconds=120)
    truth = s.submap[:, None] == s.submap[None, :]
    truth[0, 8] = truth[8, 0] = True  # a revisit: submap 2 (300 s later) saw submap 0's wall
    errors = mined_pair_errors(m, truth)
    assert errors["false_positive_share"] == 0.0 and errors["false_negative_share"] == 2 / errors["negatives"]
    d = np.eye(5, dtype=np.float32)[s.submap]
    good = within_vs_cross_auc(lambda q, r: q @ r.T, d, s)
    assert good["auc"] == 1.0 and good["cross_pairs"] == 2 * 12 * 8
    assert within_vs_cross_auc(lambda q, r: 1.0 - q @ r.T, d, s)["auc"] == 0.0


def test_train_self_supervised_cli_fine_tunes_a_checkpoint(tmp_path):
    from test_training import make_place_sequence

    from colonslam.cli import main
    from colonslam.features.checkpoint import load_checkpoint

    root = tmp_path / "data"
    make_place_sequence(root / "train" / "a", 30, [0, 1, 2, 1, 3, 0], keyframes=4)
    make_place_sequence(root / "val", 31, [0, 1, 0, 2, 1], keyframes=4)
    for name, seed in (("u1", 40), ("u2", 41), ("v1", 42), ("v2", 43)):
        make_place_sequence(root / "unlabelled" / name, seed, [0, 1, 2], keyframes=4)
    small = ["--set", "backbone.input_size=96", "--set", "queries_per_epoch=32", "--set", "remine_every=16",
             "--set", "batch_size=16", "--set", "max_epochs=1"]
    init = tmp_path / "L.pt"
    assert main(["train", "--sequences", str(root / "train"), "--val", str(root / "val"), "--out", str(init),
                 "--cache-dir", str(tmp_path / "cache"), *small]) == 0
    out = tmp_path / "adapted.pt"
    unlabelled = [str(root / "unlabelled" / n) for n in ("u1", "u2")]
    assert main(["train", "--self-supervised", *unlabelled, "--val", str(root / "unlabelled" / "v1"),
                 str(root / "unlabelled" / "v2"), "--init", str(init), "--out", str(out),
                 "--cache-dir", str(tmp_path / "cache"), *small, "--set", "lr_head=0", "--set", "lr_backbone=0"]) == 0
    adapted, start = load_checkpoint(out), load_checkpoint(init)
    # nothing learnt (lr 0): the starting model is kept, not a trained epoch that is no better
    assert adapted.info["best_epoch"] == 0
    assert adapted.info["self_supervised"] and adapted.info["initial_checkpoint"] == str(init)
    # labelled validation colons: th_sim re-calibrated in the loop, with its provenance
    assert set(adapted.thresholds) == set(start.thresholds)
    assert adapted.info["calibration"]["network"]["in_loop"]["prior"] is True
    log = [json.loads(line) for line in (tmp_path / "adapted.pt.log.jsonl").read_text().splitlines()]
    assert log[0]["self_supervised"] and log[0]["train_keyframes"] == 2 * 3 * 4
    # a single exploration without times has no negatives: one line, exit 2
    assert main(["train", "--self-supervised", unlabelled[0], "--val", *unlabelled, "--init", str(init),
                 "--out", str(tmp_path / "x.pt"), *small]) == 2
    assert main(["train", "--sequences", unlabelled[0], "--self-supervised", unlabelled[1], "--val",
                 str(root / "val"), "--out", str(tmp_path / "y.pt")]) == 2
