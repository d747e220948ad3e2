"""The map's keyframe descriptors, kept as one growing matrix so a window is a single gather.

Each submap's descriptors are appended once when it joins the map; scoring a window then costs
one row gather and one batched similarity call, never a re-description of map keyframes.
``SimilarityMemo`` and ``MatchMemo`` let several runs over the same sequence (a threshold sweep)
share the similarity blocks and LightGlue match counts that do not depend on the run's decisions.
They are the only memos of pair results: one run never asks for a pair twice, and the ablation
passes none so that each of its rows pays for its own work.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from colonslam.io.model import Keyframe


class DescriptorStore:
    def __init__(self, dim: int | None = None, capacity: int = 256):
        self._matrix: np.ndarray | None = None if dim is None else np.zeros((capacity, dim), np.float32)
        self._size = 0
        self._rows: dict[int, tuple[int, int]] = {}  # submap id -> (start, stop)

    def __contains__(self, submap: int) -> bool:
        return submap in self._rows

    def __len__(self) -> int:
        return self._size

    @property
    def dim(self) -> int | None:
        return None if self._matrix is None else self._matrix.shape[1]

    def add(self, submap: int, descriptors: np.ndarray) -> None:
        descriptors = np.asarray(descriptors, dtype=np.float32)
        if descriptors.ndim != 2 or len(descriptors) == 0:
            raise ValueError(f"submap {submap}: expected a non-empty (K, D) descriptor array")
        if submap in self._rows:
            raise ValueError(f"submap {submap} is already in the store")
        if self._matrix is None:
            self._matrix = np.zeros((max(256, 2 * len(descriptors)), descriptors.shape[1]), np.float32)
        if descriptors.shape[1] != self._matrix.shape[1]:
            raise ValueError(f"submap {submap}: descriptor dim {descriptors.shape[1]} != {self._matrix.shape[1]}")
        needed = self._size + len(descriptors)
        if needed > len(self._matrix):
            grown = np.zeros((max(needed, 2 * len(self._matrix)), self._matrix.shape[1]), np.float32)
            grown[: self._size] = self._matrix[: self._size]
            self._matrix = grown
        self._matrix[self._size:needed] = descriptors
        self._rows[submap] = (self._size, needed)
        self._size = needed

    def rows(self, submap: int) -> np.ndarray:
        start, stop = self._rows[submap]
        return np.arange(start, stop)

    def length(self, submap: int) -> int:
        start, stop = self._rows[submap]
        return stop - start

    def get(self, submap: int) -> np.ndarray:
        start, stop = self._rows[submap]
        return self._matrix[start:stop]

    def gather(self, submaps: list[int]) -> np.ndarray:
        """(R, D): the descriptors of the given submaps, concatenated in order."""
        if not submaps:
            return np.zeros((0, self.dim or 0), np.float32)
        index = np.concatenate([self.rows(s) for s in submaps])
        return self._matrix[index]


class SimilarityMemo:
    """(query submap, map submap) -> similarity block, for one scorer on one sequence."""

    def __init__(self):
        self._blocks: dict[tuple[int, int], np.ndarray] = {}
        self.hits = 0
        self.misses = 0

    def get(self, query: int, reference: int) -> np.ndarray | None:
        block = self._blocks.get((query, reference))
        if block is None:
            self.misses += 1
        else:
            self.hits += 1
        return block

    def put(self, query: int, reference: int, block: np.ndarray) -> None:
        self._blocks[(query, reference)] = block


class MatchMemo:
    """(image a, image b) -> LightGlue match count, for one matcher on one sequence."""

    def __init__(self):
        self.counts: dict[tuple[str, str], int] = {}

    def counter(self, matcher) -> Callable[[Keyframe, Keyframe], int]:
        """``matcher.count_matches`` through the memo: each pair is matched once."""
        def count(a: Keyframe, b: Keyframe) -> int:
            key = (str(a.image_path), str(b.image_path))
            if key not in self.counts:
                self.counts[key] = int(matcher.count_matches(a, b))
            return self.counts[key]
        return count


def window_similarity(scorer, query_id: int, query: np.ndarray, store: DescriptorStore, submaps: list[int],
                      memo: SimilarityMemo | None = None) -> np.ndarray:
    """(K, R) similarities of the query keyframes against the given map submaps, in one call.

    With a memo only the blocks not seen before are computed (still in one batched call).
    """
    if not submaps:
        return np.zeros((len(query), 0), np.float32)
    if memo is None:
        return np.asarray(scorer.similarity(query, store.gather(submaps)), dtype=np.float32)
    blocks = {s: memo.get(query_id, s) for s in submaps}
    missing = [s for s, b in blocks.items() if b is None]
    if missing:
        fresh = np.asarray(scorer.similarity(query, store.gather(missing)), dtype=np.float32)
        start = 0
        for s in missing:
            stop = start + store.length(s)
            blocks[s] = fresh[:, start:stop]
            memo.put(query_id, s, blocks[s])
            start = stop
    return np.concatenate([blocks[s] for s in submaps], axis=1)
