"""Scoring rules of the ColonSLAM loop (docs/algorithm.md, steps 2-3), as pure array functions.

Inputs are one similarity matrix ``sim`` (K query keyframes x R map keyframes) for the whole
search window, with the map keyframes laid out submap by submap and the submaps node by node,
so every rule is a reduction over contiguous column segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np


def segment_offsets(lengths: np.ndarray) -> np.ndarray:
    """Start index of each segment of the given lengths (all lengths must be >= 1)."""
    lengths = np.asarray(lengths, dtype=np.int64)
    return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)


def topk_mean_per_submap(sim: np.ndarray, submap_lengths: np.ndarray, k: int = 3) -> np.ndarray:
    """(K, S): per query keyframe, the mean of its top-k similarities against each submap.

    A submap with fewer than k keyframes averages the ones it has.
    """
    sim = np.asarray(sim, dtype=np.float32)
    lengths = np.asarray(submap_lengths, dtype=np.int64)
    num_q, num_r = sim.shape
    if lengths.sum() != num_r:
        raise ValueError(f"submap lengths sum to {lengths.sum()}, similarity has {num_r} columns")
    if len(lengths) == 0:
        return np.zeros((num_q, 0), np.float32)
    width = int(lengths.max())
    starts = segment_offsets(lengths)
    cols = starts[:, None] + np.arange(width)[None, :]
    valid = np.arange(width)[None, :] < lengths[:, None]
    cols = np.where(valid, cols, num_r)  # padding points at an appended -inf column
    padded = np.concatenate([sim, np.full((num_q, 1), -np.inf, np.float32)], axis=1)[:, cols]
    kk = min(k, width)
    if width > kk:
        top = -np.partition(-padded, kk - 1, axis=2)[:, :, :kk]
    else:
        top = padded
    top = np.where(np.isfinite(top), top, 0.0)
    return top.sum(axis=2) / np.minimum(lengths, kk)[None, :].astype(np.float32)


def max_per_node(submap_scores: np.ndarray, submaps_per_node: np.ndarray) -> np.ndarray:
    """(K, N): a node's score is the best of its submaps' scores (submaps grouped by node)."""
    counts = np.asarray(submaps_per_node, dtype=np.int64)
    if len(counts) == 0:
        return np.zeros((submap_scores.shape[0], 0), np.float32)
    return np.maximum.reduceat(submap_scores, segment_offsets(counts), axis=1)


@dataclass
class Candidate:
    node: int  # index into the window's node list
    votes: int
    score: float  # vote: median of the vote scores (votes > 0), else of the node's scores; coverage: its score

    def to_dict(self, node_ids: list[int]) -> dict:
        return {"node": int(node_ids[self.node]), "score": float(self.score), "votes": int(self.votes)}


@dataclass
class Verdict:
    """The network's answer for one submap: the most-voted node and score_L, plus a ranking."""

    best: int | None  # window index of the most-voted node
    score_l: float | None
    ranking: list[Candidate]  # all window nodes, most promising first


def vote(node_scores: np.ndarray) -> Verdict:
    """Each keyframe votes for its best node; score_L = median vote score of the most-voted node.

    Ties in vote count go to the higher median. Nodes that got no vote are ranked after the voted
    ones by the median of their per-keyframe scores, so LightGlue can still try them in order.
    """
    num_q, num_n = node_scores.shape
    if num_q == 0 or num_n == 0:
        return Verdict(None, None, [])
    choice = np.argmax(node_scores, axis=1)
    chosen_scores = node_scores[np.arange(num_q), choice]
    ranking = []
    for n in range(num_n):
        mine = chosen_scores[choice == n]
        if len(mine):
            ranking.append(Candidate(n, len(mine), float(np.median(mine))))
        else:
            ranking.append(Candidate(n, 0, float(np.median(node_scores[:, n]))))
    # Stable sort: equal (votes, score) keep window order (nearest / newest first).
    ranking.sort(key=lambda c: (-c.votes, -c.score))
    best = ranking[0]
    return Verdict(best.node, best.score, ranking)


def reached_by(scores: np.ndarray, fraction: float, axis: int = 0) -> np.ndarray:
    """The score that at least ``fraction`` of the entries along ``axis`` reach (at least one entry)."""
    n = scores.shape[axis]
    rank = max(int(np.ceil(fraction * n)) - 1, 0)
    return -np.partition(-scores, rank, axis=axis).take(rank, axis=axis)


def coverage(sim: np.ndarray, submap_lengths: np.ndarray, submaps_per_node: np.ndarray, top_k: int = 3,
             fraction: float = 0.7) -> Verdict:
    """A submap scores what ``fraction`` of the query's keyframes reach against it *and* ``fraction``
    of its own keyframes reach against the query (a map keyframe: its best similarity to any query
    keyframe); a node scores as its best submap.

    Not the paper's rule. The paper's vote lets the keyframes that saw a shared strip of wall decide
    alone, so a perfect image-level localizer merges neighbouring places; asking most keyframes on
    both sides to agree is what "the two submaps saw mostly the same wall" means image by image
    (docs/evaluation.md has the measured ceilings). ``votes`` still counts each keyframe's best node.
    """
    lengths = np.asarray(submap_lengths, np.int64)
    counts = np.asarray(submaps_per_node, np.int64)
    num_q = sim.shape[0]
    if num_q == 0 or len(counts) == 0:
        return Verdict(None, None, [])
    sim = np.asarray(sim, np.float32)
    per_submap = topk_mean_per_submap(sim, lengths, top_k)
    forward = reached_by(per_submap, fraction)
    best_query = sim.max(axis=0)
    backward = np.array([reached_by(best_query[a:a + n], fraction) for a, n in zip(segment_offsets(lengths), lengths)],
                        np.float32)
    node_scores = max_per_node(np.minimum(forward, backward)[None, :], counts)[0]
    votes = np.bincount(np.argmax(max_per_node(per_submap, counts), axis=1), minlength=len(counts))
    ranking = [Candidate(n, int(votes[n]), float(node_scores[n])) for n in range(len(counts))]
    ranking.sort(key=lambda c: -c.score)  # stable: equal scores keep window order
    return Verdict(ranking[0].node, ranking[0].score, ranking)


def voting_scores(sim: np.ndarray, keyframes_per_node: np.ndarray, threshold: float) -> np.ndarray:
    """(N,): per node, the fraction of (query keyframe, node keyframe) pairs with sim > threshold."""
    counts = np.asarray(keyframes_per_node, dtype=np.int64)
    if len(counts) == 0 or sim.shape[0] == 0:
        return np.zeros(len(counts), np.float32)
    above = (np.asarray(sim) > threshold).astype(np.float32).sum(axis=0)
    return np.add.reduceat(above, segment_offsets(counts)) / (counts * sim.shape[0])


def voting_ranking(votes: np.ndarray) -> list[Candidate]:
    order = sorted(range(len(votes)), key=lambda n: -float(votes[n]))
    return [Candidate(n, 0, float(votes[n])) for n in order]


def largest_covisible_set(self_sim: np.ndarray, threshold: float) -> np.ndarray:
    """Indices (sorted) of the largest set of a submap's keyframes that are pairwise covisible.

    Covisible means both directed similarities exceed the threshold (the network is asymmetric).
    Ties go to the set holding the earliest keyframe; a lone keyframe is a set of one.
    """
    k = self_sim.shape[0]
    if k <= 1:
        return np.arange(k)
    mutual = np.minimum(self_sim, self_sim.T) > threshold
    graph = nx.Graph()
    graph.add_nodes_from(range(k))
    graph.add_edges_from((i, j) for i in range(k) for j in range(i + 1, k) if mutual[i, j])
    best = max(nx.find_cliques(graph), key=lambda c: (len(c), -min(c)))
    return np.array(sorted(best), dtype=np.int64)


def sample_indices(n: int, how: str = "first_middle_last") -> list[int]:
    """Which keyframes of a submap LightGlue tries: first, middle and last (deduplicated)."""
    if n <= 0:
        return []
    if how == "all":
        return list(range(n))
    return list(dict.fromkeys([0, n // 2, n - 1]))
