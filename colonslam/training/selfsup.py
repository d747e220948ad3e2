"""Adaptation without labels: pairs that the structure of a SLAM run vouches for, and the same
structure as a transfer test on real frames.

A user's own sequences carry no place labels, but two facts hold by construction:
- keyframes of one metric submap see the same wall: the SLAM tracked them continuously, so
  keyframes at most ``window`` apart are positives (farther ones of the same submap: unused);
- keyframes of two different explorations (sequence folders) are treated as different places,
  and so, optionally, are keyframes of one exploration more than ``far_seconds`` apart in time.
  Neither is certain (two explorations of one patient pass the same colon; a long-term revisit
  returns to a place minutes later), which is why the far-in-time rule is off by default: on the
  simulator it is measurable how often it is wrong (``mined_pair_errors``).

``colonslam train --self-supervised SEQUENCES...`` fine-tunes L on such pairs, starting from a
checkpoint (the shipped one by default). ``within_vs_cross_auc`` is the matching test: how well a
scorer separates within-submap pairs from cross-exploration pairs, e.g. on real keyframes of two
explorations of one patient. A scorer that cannot separate those cannot localize on that data.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from colonslam.io.model import CovisibilityLabels
from colonslam.training.calibration import roc_auc
from colonslam.training.data import PairMasks, TrainingSequence


@dataclass
class Structure:
    """What a SLAM run tells about each keyframe, without labels."""

    submap: np.ndarray  # (N,) submap id, unique across explorations
    index: np.ndarray  # (N,) position inside its submap
    exploration: np.ndarray  # (N,) which exploration (sequence folder) it comes from
    time: np.ndarray  # (N,) seconds within its exploration (NaN: unknown)


def structure_of(sequences: list[TrainingSequence]) -> Structure:
    submap, index, exploration, time = [], [], [], []
    offset = 0
    for number, seq in enumerate(sequences):
        submap.append(seq.submap + offset)
        offset += int(seq.submap.max()) + 1 if len(seq.submap) else 0
        index.append(seq.index)
        exploration.append(np.full(len(seq), number))
        time.append(np.array([np.nan if kf.timestamp is None else kf.timestamp for kf in seq.keyframes]))
    cat = lambda parts, dtype: np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)
    return Structure(cat(submap, np.int64), cat(index, np.int64), cat(exploration, np.int64), cat(time, np.float64))


def structural_masks(structure: Structure, window: int, far_seconds: float = 0.0) -> PairMasks:
    """Positives: same submap, at most ``window`` apart. Negatives: other explorations, and with
    ``far_seconds`` > 0 other submaps of the same exploration at least that far apart in time."""
    s = structure
    same_submap = s.submap[:, None] == s.submap[None, :]
    near = same_submap & (np.abs(s.index[:, None] - s.index[None, :]) <= window)
    np.fill_diagonal(near, False)
    negatives = s.exploration[:, None] != s.exploration[None, :]
    if far_seconds > 0:
        gap = np.abs(s.time[:, None] - s.time[None, :])
        same = ~negatives & ~same_submap & (gap >= far_seconds)  # NaN times compare False: never used
        negatives = negatives | same
    return PairMasks(near, np.zeros_like(near), negatives)


def merge(sequences: list[TrainingSequence], name: str = "unlabelled") -> tuple[TrainingSequence, Structure]:
    """All sequences as one (so negatives may cross explorations), with their structure."""
    structure = structure_of(sequences)
    masks = [s.masks for s in sequences]
    merged = TrainingSequence(
        name, structure.submap, structure.index, CovisibilityLabels([]),
        torch.cat([s.features for s in sequences]), torch.cat(masks) if masks[0] is not None else None,
        [kf for s in sequences for kf in s.keyframes])
    return merged, structure


def mined_pair_errors(masks: PairMasks, truth: np.ndarray) -> dict:
    """Against a keyframe covisibility ground truth (simulator): the share of mined positives that
    saw no common wall and of mined negatives that did."""
    pos, neg = masks.positives, masks.negatives
    return {"positives": int(pos.sum()), "negatives": int(neg.sum()),
            "false_positive_share": float((pos & ~truth).sum() / max(pos.sum(), 1)),
            "false_negative_share": float((neg & truth).sum() / max(neg.sum(), 1))}


def within_vs_cross_auc(similarity: Callable[[np.ndarray, np.ndarray], np.ndarray], descriptors: np.ndarray,
                        structure: Structure) -> dict:
    """AUC of within-submap pairs (all of them, both orders) against cross-exploration pairs."""
    sim = np.asarray(similarity(descriptors, descriptors), np.float64)
    same = structure.submap[:, None] == structure.submap[None, :]
    np.fill_diagonal(same, False)
    cross = structure.exploration[:, None] != structure.exploration[None, :]
    return {"auc": roc_auc(sim[same], sim[cross]), "within_pairs": int(same.sum()), "cross_pairs": int(cross.sum())}
