"""The shipped checkpoint: loads offline by default and beats the untrained cosine baseline on a
held-out simulated colon (the demo profile, seed 3000: never seen in training or calibration).

The held-out colon is a whole demo-profile one because that is what L was trained for: on the
tiny profile (rectum and sigmoid only, 256x208) neither L nor cosine separates places (submap
AUC 0.50-0.60 on seed 3001), so an ordering there would be noise."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import HELD_OUT_DEMO_SEED

from colonslam.features.api import PlaceScorer
from colonslam.features.backbones import build_backbone
from colonslam.features.cache import ArrayCache
from colonslam.features.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint, load_scorer
from colonslam.features.network import CosineScorer, NetworkScorer, cosine_similarity
from colonslam.io.sequence import read_sequence
from colonslam.training.calibration import roc_auc
from colonslam.training.data import from_sequence
from colonslam.training.evaluate import mlp_similarity, score_split
from colonslam.training.loop import PairSet, TrainConfig, describe

pytestmark = pytest.mark.usefixtures("one_torch_thread")


HELD_OUT_SEED = HELD_OUT_DEMO_SEED  # the session's demo colon (conftest.demo_colon)

def test_shipped_checkpoint_loads_by_default_with_calibrated_thresholds():
    assert DEFAULT_CHECKPOINT.is_file() and DEFAULT_CHECKPOINT.stat().st_size < 12e6  # three heads, folded
    network = load_scorer()
    retrieval = load_scorer("retrieval")
    assert isinstance(network, NetworkScorer) and isinstance(network, PlaceScorer)
    assert isinstance(retrieval, CosineScorer)
    stored = load_checkpoint(DEFAULT_CHECKPOINT)
    assert network.threshold == stored.thresholds["network"] and retrieval.threshold == stored.thresholds["retrieval"]
    assert 0.0 < network.threshold < 1.0 and 0.0 < retrieval.threshold < 1.0
    assert stored.info["train_seeds"] and all(1000 <= s < 2000 for s in stored.info["train_seeds"])
    assert stored.info["val_seeds"] and all(2000 <= s < 3000 for s in stored.info["val_seeds"])
    # the held-out colons these tests simulate were never seen in training or calibration
    assert HELD_OUT_SEED not in stored.info["train_seeds"] + stored.info["val_seeds"]


def test_shipped_network_beats_the_untrained_cosine_baseline(demo_colon):
    network = load_checkpoint(DEFAULT_CHECKPOINT)
    sequence = read_sequence(demo_colon)
    seq = from_sequence(sequence, network.backbone, ArrayCache("trunk"))
    pairs = PairSet.build([seq], TrainConfig(use_ground_truth=False))
    tuned = describe(network.backbone, pairs).numpy()
    base = describe(build_backbone(network.backbone.config), pairs).numpy()
    ours = score_split([seq], [tuned], mlp_similarity(network.head), seed=0)
    baseline = score_split([seq], [base], cosine_similarity, seed=0)
    assert roc_auc(ours.submap_pos, ours.submap_neg) > roc_auc(baseline.submap_pos, baseline.submap_neg)
    assert roc_auc(ours.keyframe_pos, ours.keyframe_neg) > roc_auc(baseline.keyframe_pos, baseline.keyframe_neg)
    # the scorer the SLAM loop gets computes the same descriptors (training caches the trunk in float16)
    scorer = load_scorer()
    d = scorer.describe(sequence.submaps[0].keyframes[:3])
    assert np.abs(d - tuned[:3]).max() < 1e-4 and np.all((d @ tuned[:3].T).diagonal() > 0.9999)


def test_shipped_network_beats_cosine_in_the_loop(demo_colon, tmp_path):
    """The loop (L + prior vs cosine retrieval + prior, each at its calibrated th_sim) on the fresh
    held-out colon: the F0.5 of the maps, not a pair statistic. Both scorers read the same
    fine-tuned backbone, so the second loop reads the first one's descriptors from the disk cache."""
    from colonslam.evaluation.metrics import evaluate_nodes
    from colonslam.topo.config import SLAMConfig
    from colonslam.topo.slam import map_sequence

    sequence = read_sequence(demo_colon)
    f05 = {}
    for mode in ("network", "retrieval"):
        tmap = map_sequence(sequence, SLAMConfig(mode=mode, prior=True), load_scorer(mode, cache_dir=tmp_path), None)
        f05[mode] = evaluate_nodes(tmap.nodes, sequence.labels).f05
    assert f05["network"] > f05["retrieval"], f05
