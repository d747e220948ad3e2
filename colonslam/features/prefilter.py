"""A cheap screen in front of LightGlue: mutual nearest neighbours of the cached descriptors.

Most image pairs the loop tries for a submap that starts a new place are far below th_LG, and
each costs a LightGlue call (hundreds of milliseconds to seconds on a CPU). Two images of the
same wall share many descriptors that are each other's nearest neighbour with a high cosine;
two different places share few. Counting those mutual nearest neighbours is one matrix product
per pair, batched here over every candidate image of one query, so the screen costs a few
percent of one LightGlue call.

The count is not a hard upper bound on LightGlue's matches (LightGlue also matches points whose
raw descriptors disagree), so the screen's bound is relative and calibrated per matcher: a pair
goes on to LightGlue when ``mutual >= ratio * th_LG``. The ratio was chosen from measured pairs
(``bench/trigger.py``) so that at most 1 % of the pairs LightGlue accepts are dropped; a pair
LightGlue accepts with many matches has correspondingly many mutual neighbours.
"""

from __future__ import annotations

import math
from collections.abc import Sequence as Seq
from dataclasses import dataclass

import numpy as np
import torch

PAIR_BLOCK_BYTES = 64 << 20  # similarity block per chunk of candidates: bounds memory


@dataclass
class PrefilterConfig:
    enabled: bool = True
    min_similarity: float | None = None  # a mutual neighbour counts only above this cosine (None: the matcher's)
    ratio: float | None = None  # a pair can still pass when mutual >= ratio * th_LG (None: the matcher's)


def mutual_counts(query: np.ndarray | torch.Tensor, candidates: Seq[np.ndarray | torch.Tensor],
                  min_similarity: float | Seq[float], device: torch.device | str = "cpu") -> np.ndarray:
    """Mutual-nearest-neighbour counts of one query image against many candidate images.

    ``query`` (N, D) and each candidate (M_i, D) hold L2-normalised descriptors. A pair (a, b) of
    keypoints counts when b is a's nearest neighbour in the candidate, a is b's in the query, and
    their cosine exceeds ``min_similarity`` (>= 0); query keypoints tied for b's nearest all count
    (ties only make the screen more permissive). Returns (C,) counts, or (C, T) for T floors.
    """
    thresholds = np.atleast_1d(np.asarray(min_similarity, np.float32))
    if (thresholds < 0).any():
        raise ValueError("mutual_counts needs cosine floors >= 0 (padding scores 0 and must never count)")
    out = np.zeros((len(candidates), len(thresholds)), np.int64)
    q = torch.as_tensor(query, dtype=torch.float32).to(device)
    if len(q) and len(candidates):
        sizes = [len(c) for c in candidates]
        width = max(max(sizes), 1)
        step = max(1, PAIR_BLOCK_BYTES // (4 * len(q) * width))
        limits = torch.as_tensor(thresholds, device=q.device)
        for start in range(0, len(candidates), step):
            chunk = range(start, min(start + step, len(candidates)))
            # zero rows pad the shorter candidates: their cosine 0 never passes a floor >= 0
            padded = torch.zeros((len(chunk), width, q.shape[1]), dtype=torch.float32, device=q.device)
            for k, i in enumerate(chunk):
                if sizes[i]:
                    padded[k, :sizes[i]] = torch.as_tensor(candidates[i], dtype=torch.float32).to(q.device)
            # one product; a's nearest neighbour b is mutual when no query keypoint is closer to b
            # than a (the column maximum: amax across rows is cheap where argmax is not)
            sims = torch.einsum("nd,cmd->cnm", q, padded)  # (c, N, M)
            best, neighbour = sims.max(dim=2)  # (c, N) per query keypoint
            mutual = sims.amax(dim=1).gather(1, neighbour) <= best
            above = mutual[..., None] & (best[..., None] > limits)
            out[start:start + len(chunk)] = above.sum(dim=1).cpu().numpy()
    return out[:, 0] if np.ndim(min_similarity) == 0 else out


def minimum_count(th_lg: int, config: PrefilterConfig) -> int:
    """Fewest mutual neighbours a pair needs to go on to LightGlue."""
    return max(0, math.ceil((config.ratio or 0.0) * th_lg))


def screen(counts: Seq[int], th_lg: int, config: PrefilterConfig) -> list[int]:
    """Indices of the pairs that can still pass, most mutual neighbours first (ties: given order)."""
    counts = np.asarray(counts, np.int64)
    if not config.enabled:
        return list(range(len(counts)))
    keep = np.flatnonzero(counts >= minimum_count(th_lg, config))
    return keep[np.argsort(-counts[keep], kind="stable")].tolist()
