"""Scorers and matchers with constructed answers, for checking the loop's rules exactly.

``TableScorer`` encodes each keyframe as its (submap, index) key and answers similarities from a
function of two keys; ``TableMatcher`` answers match counts the same way. They satisfy the
``PlaceScorer`` / ``Matcher`` contracts, so the loop cannot tell them from the real models.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from collections.abc import Sequence as Seq
from pathlib import Path

import numpy as np

from colonslam.io.model import Keyframe, Submap

Key = tuple[int, int]  # (submap id, keyframe index)
_KEY = re.compile(r"s(\d+)_k(\d+)")


def make_submap(submap_id: int, num_keyframes: int = 5) -> Submap:
    keyframes = [Keyframe(image_path=Path(f"s{submap_id}_k{k}.png"), frame=submap_id * 100 + k)
                 for k in range(num_keyframes)]
    return Submap(id=submap_id, name=str(submap_id), keyframes=keyframes)


def key_of(keyframe: Keyframe) -> Key:
    match = _KEY.search(keyframe.image_path.name)
    if match is None:
        raise ValueError(f"not a constructed keyframe: {keyframe.image_path}")
    return int(match.group(1)), int(match.group(2))


class TableScorer:
    """sim(query key, map key) from a function; descriptors are the keys themselves."""

    name = "table"

    def __init__(self, sim: Callable[[Key, Key], float], threshold: float = 0.95):
        self.sim = sim
        self.threshold = threshold
        self.describe_calls: list[Key] = []
        self.similarity_calls = 0
        self.pairs_scored = 0

    def describe(self, keyframes: Seq[Keyframe]) -> np.ndarray:
        keys = [key_of(kf) for kf in keyframes]
        self.describe_calls.extend(keys)
        return np.array(keys, dtype=np.float32).reshape(len(keys), 2)

    def similarity(self, query: np.ndarray, reference: np.ndarray) -> np.ndarray:
        self.similarity_calls += 1
        self.pairs_scored += len(query) * len(reference)
        q = [tuple(int(v) for v in row) for row in query]
        r = [tuple(int(v) for v in row) for row in reference]
        return np.array([[self.sim(a, b) for b in r] for a in q], dtype=np.float32).reshape(len(q), len(r))


class TableMatcher:
    """count(query key, map key) from a function; remembers every pair it was asked about."""

    name = "table-matcher"

    def __init__(self, count: Callable[[Key, Key], int], threshold: int = 100):
        self.count = count
        self.threshold = threshold
        self.pairs: list[tuple[Key, Key]] = []

    def count_matches(self, a: Keyframe, b: Keyframe) -> int:
        pair = (key_of(a), key_of(b))
        self.pairs.append(pair)
        return int(self.count(*pair))
