"""Labelled sequences as training data: cached trunk activations and the positive / negative rule.

Which keyframe pairs show the same place (DESIGN.md §4.1):
- the same submap: a metric submap is one tracked stretch (~5 s, ~15 keyframes) but its first and
  last keyframes need not see the same wall; only keyframes at most ``same_submap_window`` apart
  are positives, the farther ones of the same submap are neither positive nor negative. (On the
  simulator, 3 keyframes apart the camera moved a median 13 mm along the colon, p90 22 mm, and
  turned a median 18 degrees: still the same wall; 6 apart, 29 mm and 31 degrees.)
- other submaps on the same ``labels.txt`` line: a label says two submaps image a common stretch
  of wall, not that every pair of their keyframes does (on the simulator only 29% of such
  keyframe pairs are within 20 mm of each other along the colon). Mining therefore keeps, per
  labelled submap, only the ``positives_per_submap`` keyframes closest to the query in descriptor
  space, the same top-3 the SLAM loop averages when it scores a submap.
- negatives: keyframes of the same sequence in submaps not labelled covisible. Pairs across
  sequences are never used (two sequences may come from one patient).
Simulated sequences also carry the geometric overlap of every submap pair
(``ground_truth/covisibility.json``). Labels are a partition (each submap on at most one line), so
some truly overlapping pairs sit on different lines; with ``use_ground_truth`` such pairs (overlap
>= the simulator's covisibility threshold) are positives too, and pairs with any overlap above
``negative_max_overlap`` are never negatives: the hardest "negative" would otherwise often be the
same wall.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence as Seq

import numpy as np
import torch

from colonslam.errors import SequenceError
from colonslam.features.backbones import Backbone
from colonslam.features.cache import ArrayCache, config_key, image_digest
from colonslam.features.descriptors import batched, preprocess, preprocess_key
from colonslam.features.masks import MaskConfig
from colonslam.io.model import CovisibilityLabels, Keyframe, Sequence
from colonslam.io.sequence import KEYFRAME_DIR, read_sequence


@dataclass
class TrainingSequence:
    name: str
    submap: np.ndarray  # (N,) submap id of each keyframe
    index: np.ndarray  # (N,) position of the keyframe inside its submap
    labels: CovisibilityLabels
    features: torch.Tensor  # (N, ...) float16 trunk activations
    masks: torch.Tensor | None  # (N, h, w) float16 field-of-view weights at feature resolution (CNN)
    keyframes: list[Keyframe]
    overlap: np.ndarray | None = None  # (S, S) simulator ground truth: wall overlap of submap pairs
    overlap_threshold: float = 0.3  # overlap at which the simulator calls two submaps covisible

    def __len__(self) -> int:
        return len(self.submap)


@dataclass(frozen=True)
class PairMasks:
    near: np.ndarray  # (N, N) same submap, at most the window apart
    cross: np.ndarray  # (N, N) other submaps that image the same place
    negatives: np.ndarray  # (N, N)

    @property
    def positives(self) -> np.ndarray:
        return self.near | self.cross


def find_sequences(paths: Seq[str | Path]) -> list[Path]:
    """Each path is a sequence folder, or a folder whose sub-folders are sequences."""
    found: list[Path] = []
    for path in map(Path, paths):
        if not path.is_dir():
            raise SequenceError(path, "sequence folder does not exist")
        if any((d / KEYFRAME_DIR).is_dir() for d in path.iterdir() if d.is_dir()):
            found.append(path)
            continue
        children = sorted(d for d in path.iterdir() if d.is_dir() and any(
            (s / KEYFRAME_DIR).is_dir() for s in d.iterdir() if s.is_dir()))
        if not children:
            raise SequenceError(path, "neither a sequence nor a folder of sequences")
        found.extend(children)
    return found


def pair_masks(submap: np.ndarray, index: np.ndarray, labels: CovisibilityLabels, same_submap_window: int,
               overlap: np.ndarray | None = None, overlap_threshold: float = 0.3,
               negative_max_overlap: float = 0.05) -> PairMasks:
    """Keyframe-pair masks by the rule in the module docstring (``overlap``: optional ground truth)."""
    submap, index = np.asarray(submap), np.asarray(index)
    ids = np.arange(int(submap.max()) + 1 if len(submap) else 0)
    covisible = np.array([[labels.covisible(int(a), int(b)) for b in ids] for a in ids], bool).reshape(len(ids), -1)
    allowed = np.ones_like(covisible)
    if overlap is not None:
        overlap = np.asarray(overlap)[:len(ids), :len(ids)]
        covisible |= overlap >= overlap_threshold
        allowed = overlap <= negative_max_overlap
    np.fill_diagonal(covisible, False)
    same_submap = submap[:, None] == submap[None, :]
    near = same_submap & (np.abs(index[:, None] - index[None, :]) <= same_submap_window)
    np.fill_diagonal(near, False)
    cross = covisible[submap][:, submap]
    negatives = ~covisible[submap][:, submap] & allowed[submap][:, submap] & ~same_submap
    return PairMasks(near, cross, negatives)


def read_overlap(root: Path) -> tuple[np.ndarray | None, float]:
    """The simulator's submap overlap matrix and threshold, when the sequence has them."""
    path = Path(root) / "ground_truth" / "covisibility.json"
    if not path.is_file():
        return None, 0.3
    try:
        data = json.loads(path.read_text())
        return np.asarray(data["overlap"], np.float64), float(data.get("threshold", 0.3))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SequenceError(path, f"unreadable ground-truth covisibility ({exc})") from None


def _trunk_key(backbone: Backbone) -> str:
    cfg = backbone.config
    return config_key("trunk", preprocess_key(cfg.input_size, MaskConfig()), cfg.name, backbone.weights_id)


@torch.no_grad()
def trunk_features(backbone: Backbone, keyframes: Seq[Keyframe], cache: ArrayCache, batch_size: int = 8,
                   progress: Callable[[int], None] | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Frozen-trunk activations (float16) and pooled view masks of keyframes, via the cache."""
    key = _trunk_key(backbone)
    keys = [f"{image_digest(kf.image_path)}-{key}" for kf in keyframes]
    arrays: list[dict | None] = [cache.get(k) for k in keys]
    todo = [i for i, a in enumerate(arrays) if a is None]
    for chunk in batched(todo, batch_size):
        prepared = [preprocess(keyframes[i].load_image(), backbone.config.input_size, backbone.mean,
                               backbone.std) for i in chunk]
        x = torch.from_numpy(np.stack([p[0] for p in prepared]))
        feats = backbone.trunk(x)
        for j, i in enumerate(chunk):
            entry = {"f": feats[j].half().numpy()}
            if feats.ndim == 4:
                mask = torch.from_numpy(prepared[j][1])[None, None]
                entry["m"] = torch.nn.functional.adaptive_avg_pool2d(mask, feats.shape[-2:])[0, 0].half().numpy()
            cache.put(keys[i], entry)
            arrays[i] = entry
        if progress:
            progress(len(chunk))
    skipped = len(keyframes) - len(todo)
    if progress and skipped:
        progress(skipped)
    features = torch.from_numpy(np.stack([a["f"] for a in arrays]))
    masks = torch.from_numpy(np.stack([a["m"] for a in arrays])) if "m" in arrays[0] else None
    return features, masks


def load_training_sequence(path: str | Path, backbone: Backbone, cache: ArrayCache, batch_size: int = 8,
                           progress: Callable[[int], None] | None = None) -> TrainingSequence:
    sequence = read_sequence(path)
    if sequence.labels is None:
        raise SequenceError(Path(path) / "labels.txt", "training needs ground-truth labels (labels.txt)")
    return from_sequence(sequence, backbone, cache, batch_size, progress)


def from_sequence(sequence: Sequence, backbone: Backbone, cache: ArrayCache, batch_size: int = 8,
                  progress: Callable[[int], None] | None = None) -> TrainingSequence:
    keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
    submap = np.array([s.id for s in sequence.submaps for _ in s.keyframes], np.int64)
    index = np.array([i for s in sequence.submaps for i in range(len(s.keyframes))], np.int64)
    features, masks = trunk_features(backbone, keyframes, cache, batch_size, progress)
    overlap, threshold = read_overlap(sequence.root)
    if overlap is not None and overlap.shape != (len(sequence), len(sequence)):
        raise SequenceError(Path(sequence.root) / "ground_truth" / "covisibility.json",
                            f"overlap matrix is {overlap.shape}, the sequence has {len(sequence)} submaps")
    return TrainingSequence(sequence.name, submap, index, sequence.labels or CovisibilityLabels([]),
                            features, masks, keyframes, overlap, threshold)
