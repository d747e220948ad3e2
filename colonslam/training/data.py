"""Labelled sequences as training data: cached trunk activations and the positive / negative rule.

Which keyframe pairs show the same place (one definition with the labels, docs/simulator.md):
- the same submap: a metric submap is one tracked stretch (~5 s, ~15 keyframes) but its first and
  last keyframes need not see the same wall; only keyframes at most ``same_submap_window`` apart
  are positives, the farther ones of the same submap are neither positive nor negative.
- other submaps of the same place (one ``labels.txt`` line). A label says two submaps image one
  place, not that every pair of their keyframes saw the same wall: on a user's labelled data the
  miner trusts, per labelled submap, only the keyframes nearest the query in descriptor space (the
  top-3 the loop averages); a simulated sequence also knows which wall each keyframe saw, and
  then only the keyframe pairs that saw a common wall are positives.
- negatives: keyframes of the same sequence in submaps of different places; on a simulated
  sequence, never two keyframes that saw a common wall (the hardest "negative" would otherwise
  often be the same wall, seen across a place boundary). Pairs across sequences are never used
  (two sequences may come from one patient).
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Sequence as Seq
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from colonslam.errors import SequenceError
from colonslam.features.backbones import Backbone
from colonslam.features.cache import ArrayCache, config_key, image_digest
from colonslam.features.descriptors import batched, preprocess, preprocess_key
from colonslam.features.masks import MaskConfig
from colonslam.io.model import CovisibilityLabels, Keyframe, Sequence
from colonslam.io.sequence import KEYFRAME_DIR, read_sequence
from colonslam.sim.groundtruth import keyframe_covisibility_of


@dataclass
class TrainingSequence:
    name: str
    submap: np.ndarray  # (N,) submap id of each keyframe
    index: np.ndarray  # (N,) position of the keyframe inside its submap
    labels: CovisibilityLabels
    features: torch.Tensor  # (N, ...) float16 trunk activations
    masks: torch.Tensor | None  # (N, h, w) float16 field-of-view weights at feature resolution (CNN)
    keyframes: list[Keyframe]
    keyframe_overlap: np.ndarray | None = None  # (N, N) simulator ground truth: wall two keyframes saw in common
    keyframe_threshold: float = 0.1  # overlap at which the simulator calls two keyframes covisible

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
            raise SequenceError(path, "is a file, not a sequence folder" if path.exists() else
                                "sequence folder does not exist")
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
               keyframe_overlap: np.ndarray | None = None, keyframe_threshold: float = 0.1) -> PairMasks:
    """Keyframe-pair masks by the rule in the module docstring (``keyframe_overlap``: simulator truth)."""
    submap, index = np.asarray(submap), np.asarray(index)
    ids = np.arange(int(submap.max()) + 1 if len(submap) else 0)
    covisible = np.array([[labels.covisible(int(a), int(b)) for b in ids] for a in ids], bool).reshape(len(ids), -1)
    same_place = covisible[submap][:, submap]
    same_submap = submap[:, None] == submap[None, :]
    near = same_submap & (np.abs(index[:, None] - index[None, :]) <= same_submap_window)
    np.fill_diagonal(near, False)
    cross = same_place & ~same_submap
    negatives = ~same_place & ~same_submap
    if keyframe_overlap is not None:
        common_wall = np.asarray(keyframe_overlap) >= keyframe_threshold
        cross &= common_wall
        negatives &= ~common_wall
    return PairMasks(near, cross, negatives)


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
        x = torch.from_numpy(np.stack([p[0] for p in prepared])).to(next(backbone.parameters()).device)
        with torch.no_grad():
            feats = backbone.trunk(x).float().cpu()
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
    truth = keyframe_covisibility_of(sequence.root, keyframes)
    overlap, threshold = truth if truth is not None else (None, 0.1)
    return TrainingSequence(sequence.name, submap, index, sequence.labels or CovisibilityLabels([]),
                            features, masks, keyframes, overlap, threshold)
