"""The two contracts the SLAM loop relies on; implementations live beside this module.

``PlaceScorer`` is the localization network L (or the cosine retrieval baseline): it turns
keyframes into global descriptors once, then scores query descriptors against map descriptors.
``Matcher`` is local features + LightGlue: it counts matches between two keyframes. Which pairs
are tried, in which order, and when to stop is the loop's trigger a (``topo/rules.py``).
"""

from __future__ import annotations

from collections.abc import Sequence as Seq
from typing import Protocol, runtime_checkable

import numpy as np

from colonslam.io.model import Keyframe


@runtime_checkable
class PlaceScorer(Protocol):
    name: str  # "network" | "retrieval"
    threshold: float  # acceptance threshold calibrated for this scorer (th_sim for the network)

    def describe(self, keyframes: Seq[Keyframe]) -> np.ndarray:
        """(N, D) float32 L2-normalised global descriptors, one per keyframe, cached by image."""

    def similarity(self, query: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """(Q, R) scores in [0, 1] of every query descriptor against every reference descriptor.

        Not symmetric for the network: the MLP sees d_query - d_reference.
        """


@runtime_checkable
class Matcher(Protocol):
    name: str  # "aliked+lightglue" | "xfeat+lighterglue"
    threshold: int  # th_LG: a pair of images is the same place when matches > threshold

    def count_matches(self, a: Keyframe, b: Keyframe) -> int:
        """Matches between two keyframes after endoscopy masking; features come from the cache."""
