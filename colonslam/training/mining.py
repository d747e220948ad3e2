"""Pair mining: one random positive per query, the hardest negative by descriptor distance."""

from __future__ import annotations

import numpy as np


def hardest_negatives(descriptors: np.ndarray, negatives: np.ndarray, queries: np.ndarray | None = None
                      ) -> np.ndarray:
    """For each query keyframe, the index of the closest negative (L2 on unit descriptors); -1 if none.

    Descriptors are L2-normalised, so the smallest distance is the largest dot product.
    """
    d = np.asarray(descriptors, np.float32)
    rows = np.arange(len(d)) if queries is None else np.asarray(queries)
    out = np.full(len(rows), -1, np.int64)
    for start in range(0, len(rows), 1024):
        chunk = rows[start:start + 1024]
        sims = d[chunk] @ d.T
        allowed = negatives[chunk]
        sims = np.where(allowed, sims, -np.inf)
        best = np.argmax(sims, axis=1)
        out[start:start + len(chunk)] = np.where(allowed.any(axis=1), best, -1)
    return out


def random_positives(positives: np.ndarray, queries: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniformly drawn positive per query (-1 where the pool is empty)."""
    out = np.full(len(queries), -1, np.int64)
    for i, q in enumerate(queries):
        pool = np.flatnonzero(positives[q])
        if len(pool):
            out[i] = pool[rng.integers(len(pool))]
    return out


def nearest_per_submap(descriptors: np.ndarray, candidates: np.ndarray, submap: np.ndarray, queries: np.ndarray,
                       k: int) -> np.ndarray:
    """(len(queries), N) mask: of each query's candidates, the k most similar in every submap.

    This is how the loop looks at a submap (the mean of its top-3 similarities), so a label that
    says "this submap shows the same place" is trusted for its best-matching keyframes only.
    """
    d = np.asarray(descriptors, np.float32)
    sims = d[queries] @ d.T
    cand = candidates[queries]
    out = np.zeros_like(cand)
    for s in np.unique(submap):
        cols = np.flatnonzero(submap == s)
        block = np.where(cand[:, cols], sims[:, cols], -np.inf)
        if len(cols) > k:
            top = np.argpartition(-block, k - 1, axis=1)[:, :k]
        else:
            top = np.broadcast_to(np.arange(len(cols)), (len(queries), len(cols)))
        rows = np.arange(len(queries))[:, None]
        picked = np.zeros((len(queries), len(cols)), bool)
        picked[rows, top] = True
        out[:, cols] = picked & cand[:, cols]
    return out


def random_negatives(negatives: np.ndarray, queries: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return random_positives(negatives, queries, rng)


def nearby_negatives(negatives: np.ndarray, submap: np.ndarray, queries: np.ndarray, rng: np.random.Generator,
                     window: int) -> np.ndarray:
    """One random negative per query from the submaps at most ``window`` submaps away in time.

    These are the places the topological prior leaves in the loop's window (the last few places
    visited), so they are the negatives the loop actually has to reject; a random negative from the
    whole colon is usually easy. Queries without such a negative get one from the whole sequence.
    """
    submap = np.asarray(submap)
    close = np.abs(submap[queries][:, None] - submap[None, :]) <= window
    pool = np.zeros_like(negatives)
    pool[queries] = negatives[queries] & close
    empty = ~pool[queries].any(axis=1)
    pool[queries[empty]] = negatives[queries[empty]]
    return random_positives(pool, queries, rng)


def valid_queries(positives: np.ndarray, negatives: np.ndarray) -> np.ndarray:
    """Keyframes that have at least one positive and one negative."""
    return np.flatnonzero(positives.any(axis=1) & negatives.any(axis=1))
