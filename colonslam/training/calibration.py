"""Acceptance thresholds chosen on validation sequences, in the form the SLAM loop uses them.

The loop never thresholds a single keyframe pair: score_L is the median, over the keyframes that
voted for a node, of each keyframe's mean top-3 similarity against the node's best submap
(docs/algorithm.md). ``emulate_localization`` replays exactly that rule on a labelled sequence with
every earlier submap as its own candidate node (no prior, no LightGlue): each submap either joins
its most-voted earlier submap or not, and that decision is a TP (labelled covisible), an FP (not)
or an FN (a covisible earlier submap existed). The threshold maximises F0.5 of those decisions,
the precision-weighted score the evaluation reports (a false localization corrupts the map; a
missed one only leaves a duplicate node).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from colonslam.evaluation.metrics import f_beta, precision, ranking_score, recall
from colonslam.io.model import CovisibilityLabels
from colonslam.topo.rules import score_l, trigger_b
from colonslam.topo.scoring import topk_mean_per_submap

SimilarityFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """Area under the ROC curve: P(score of a random positive > a random negative), ties count half."""
    pos, neg = np.asarray(positive, np.float64), np.asarray(negative, np.float64)
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    scores = np.concatenate([pos, neg])
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    # average ranks over ties
    _, first, counts = np.unique(sorted_scores, return_index=True, return_counts=True)
    avg = first + (counts - 1) / 2.0 + 1
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[:len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def accuracy_threshold(positive: np.ndarray, negative: np.ndarray) -> tuple[float, float]:
    """The threshold (score > t means same) that maximises balanced accuracy, and that accuracy."""
    candidates = _candidates(np.concatenate([positive, negative]))
    best = (0.5, -1.0)
    for t in candidates:
        acc = 0.5 * ((positive > t).mean() + (negative <= t).mean())
        if acc > best[1]:
            best = (float(t), float(acc))
    return best


def _candidates(scores: np.ndarray) -> np.ndarray:
    values = np.unique(np.asarray(scores, np.float64))
    mids = (values[:-1] + values[1:]) / 2 if len(values) > 1 else values
    return np.concatenate([[values[0] - 1e-6] if len(values) else [0.0], mids])


@dataclass
class LoopDecisions:
    """One row per submap after the first: the vote winner, its score_L and the ground truth."""

    score: np.ndarray  # score_L of the most-voted earlier submap
    winner_correct: np.ndarray  # that submap is labelled covisible with the query submap
    has_positive: np.ndarray  # some earlier submap is labelled covisible

    def concat(self, other: LoopDecisions) -> LoopDecisions:
        return LoopDecisions(*(np.concatenate([a, b]) for a, b in
                               zip((self.score, self.winner_correct, self.has_positive),
                                   (other.score, other.winner_correct, other.has_positive))))

    def counts(self, threshold: float) -> tuple[int, int, int]:
        accepted = trigger_b(self.score, threshold)
        tp = int((accepted & self.winner_correct).sum())
        fp = int((accepted & ~self.winner_correct).sum())
        fn = int((~(accepted & self.winner_correct) & self.has_positive).sum())
        return tp, fp, fn

    def precision_recall(self, threshold: float, beta: float = 0.5) -> tuple[float, float, float]:
        """(P, R, F_beta) of the decisions at ``threshold``, under the evaluation's conventions
        (an empty precision is NaN)."""
        tp, fp, fn = self.counts(threshold)
        p, r = precision(tp, fp), recall(tp, fn)
        return p, r, f_beta(p, r, beta)


def emulate_localization(sim: np.ndarray, submap_lengths: np.ndarray, labels: CovisibilityLabels, k: int = 3
                         ) -> LoopDecisions:
    """The loop's network decision for each submap against all earlier ones (``sim`` over all keyframes).

    ``sim[a, b]`` is the similarity of keyframe a (query) against keyframe b (map), keyframes in
    submap order.
    """
    lengths = np.asarray(submap_lengths, np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)])
    scores, correct, has_pos = [], [], []
    for i in range(1, len(lengths)):
        rows = slice(starts[i], starts[i + 1])
        verdict = score_l(sim[rows, :starts[i]], lengths[:i], np.ones(i, np.int64), k)  # a node per submap
        scores.append(verdict.score_l)
        correct.append(labels.covisible(i, verdict.best))
        has_pos.append(any(labels.covisible(i, j) for j in range(i)))
    return LoopDecisions(np.array(scores, np.float64), np.array(correct, bool), np.array(has_pos, bool))


def submap_pair_scores(sim: np.ndarray, submap_lengths: np.ndarray, labels: CovisibilityLabels, k: int = 3
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Scores of every (later submap, earlier submap) pair, split into labelled covisible and not.

    The score is the median over the later submap's keyframes of their top-k mean against the
    earlier one: score_L as if every keyframe voted for that submap.
    """
    lengths = np.asarray(submap_lengths, np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)])
    pos, neg = [], []
    for i in range(1, len(lengths)):
        per_submap = topk_mean_per_submap(sim[starts[i]:starts[i + 1], :starts[i]], lengths[:i], k)
        medians = np.median(per_submap, axis=0)
        for j, score in enumerate(medians):
            (pos if labels.covisible(i, j) else neg).append(float(score))
    return np.array(pos), np.array(neg)


def best_loop_threshold(decisions: LoopDecisions, beta: float = 0.5) -> tuple[float, dict]:
    """The threshold with the highest F_beta of the emulated decisions (ties: the lower threshold)."""
    best_t, best = 1.0, (-1.0, 0.0, 0.0)
    for t in _candidates(decisions.score):
        p, r, f = decisions.precision_recall(float(t), beta)
        f = ranking_score(f)
        if f > best[0] + 1e-12:
            best_t, best = float(t), (f, p, r)
    return best_t, {"f_beta": best[0], "precision": best[1], "recall": best[2], "beta": beta,
                    "submaps": int(len(decisions.score))}


def sequence_similarity(sim_fn: SimilarityFn, descriptors: np.ndarray, block: int = 512) -> np.ndarray:
    """The full (N, N) query-by-map similarity matrix of one sequence's keyframes."""
    rows = [sim_fn(descriptors[s:s + block], descriptors) for s in range(0, len(descriptors), block)]
    return np.concatenate(rows).astype(np.float32)
