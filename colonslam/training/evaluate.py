"""How well a scoring mode separates same-place from different-place, at three levels.

- keyframe pairs: every query keyframe with a positive and a negative contributes one random
  positive pair and one random negative pair (same sequence), drawn with a fixed seed and
  independently of any model, so every method is scored on the same pairs;
- submap pairs: every (later, earlier) submap pair scored like the loop's score_L;
- loop decisions: ``calibration.emulate_localization`` at the method's threshold (P, R, F0.5).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from colonslam.features.backbones import Backbone
from colonslam.features.network import cosine_similarity
from colonslam.training.calibration import (
    LoopDecisions,
    SimilarityFn,
    accuracy_threshold,
    best_loop_threshold,
    emulate_localization,
    roc_auc,
    sequence_similarity,
    submap_pair_scores,
)
from colonslam.training.data import pair_masks
from colonslam.training.loop import PairSet, TrainConfig, describe
from colonslam.training.mining import random_negatives, random_positives, valid_queries


@dataclass
class SplitScores:
    keyframe_pos: np.ndarray
    keyframe_neg: np.ndarray
    submap_pos: np.ndarray
    submap_neg: np.ndarray
    decisions: LoopDecisions


def score_split(sequences: list, descriptors: list[np.ndarray], similarity: SimilarityFn,
                window: int = 3, seed: int = 0, k: int = 3) -> SplitScores:
    """Scores of one method on labelled sequences (``descriptors[i]`` for ``sequences[i]``)."""
    kp, kn, sp, sn, decisions = [], [], [], [], None
    for number, (seq, d) in enumerate(zip(sequences, descriptors)):
        masks = pair_masks(seq.submap, seq.index, seq.labels, window)  # labels only, as a user has them
        positives, negatives = masks.positives, masks.negatives
        queries = valid_queries(positives, negatives)
        rng = np.random.default_rng([seed, number])
        pos = random_positives(positives, queries, rng)
        neg = random_negatives(negatives, queries, rng)
        sim = sequence_similarity(similarity, d)
        kp.append(sim[queries, pos])
        kn.append(sim[queries, neg])
        lengths = np.bincount(seq.submap)
        p, n = submap_pair_scores(sim, lengths, seq.labels, k)
        sp.append(p)
        sn.append(n)
        this = emulate_localization(sim, lengths, seq.labels, k)
        decisions = this if decisions is None else decisions.concat(this)
    cat = lambda parts: np.concatenate(parts) if parts else np.zeros(0)  # noqa: E731
    return SplitScores(cat(kp), cat(kn), cat(sp), cat(sn), decisions)


def calibrate(scores: SplitScores, beta: float = 0.5) -> dict:
    """Thresholds from validation scores: the loop's (F_beta) and a keyframe-pair one (accuracy)."""
    loop_threshold, loop_stats = best_loop_threshold(scores.decisions, beta)
    pair_threshold, pair_acc = accuracy_threshold(scores.keyframe_pos, scores.keyframe_neg)
    return {"threshold": loop_threshold, "loop": loop_stats, "pair_threshold": pair_threshold,
            "pair_accuracy": pair_acc}


def metrics(scores: SplitScores, threshold: float, pair_threshold: float, beta: float = 0.5) -> dict:
    p, r, f = scores.decisions.precision_recall(threshold, beta)
    kp, kn = scores.keyframe_pos, scores.keyframe_neg
    return {
        "keyframe_pairs": int(len(kp) + len(kn)),
        "keyframe_auc": roc_auc(kp, kn),
        "keyframe_accuracy": float(0.5 * ((kp > pair_threshold).mean() + (kn <= pair_threshold).mean()))
        if len(kp) else float("nan"),
        "submap_pairs": int(len(scores.submap_pos) + len(scores.submap_neg)),
        "submap_auc": roc_auc(scores.submap_pos, scores.submap_neg),
        "loop_precision": p, "loop_recall": r, "loop_f05": f, "threshold": threshold,
        "pair_threshold": pair_threshold,
    }


def split_descriptors(backbone: Backbone, pairs: PairSet) -> list[np.ndarray]:
    d = describe(backbone, pairs).cpu().numpy()
    return [d[a:b] for a, b in zip(pairs.offsets[:-1], pairs.offsets[1:])]


def mlp_similarity(head) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    def sim(q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return head.same_probability(torch.from_numpy(q), torch.from_numpy(r)).numpy()
    return sim


def evaluate_modes(network_head, backbone: Backbone, pretrained: Backbone, pairs: PairSet, config: TrainConfig,
                   seed: int) -> dict[str, SplitScores]:
    """SplitScores of the three scoring modes on one split (same pairs for all)."""
    tuned = split_descriptors(backbone, pairs)
    base = split_descriptors(pretrained, pairs)
    seqs, w, k = pairs.sequences, config.same_submap_window, config.top_k
    return {"network": score_split(seqs, tuned, mlp_similarity(network_head), w, seed, k),
            "retrieval": score_split(seqs, tuned, cosine_similarity, w, seed, k),
            "retrieval-pretrained": score_split(seqs, base, cosine_similarity, w, seed, k)}
