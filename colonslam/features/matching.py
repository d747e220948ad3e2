"""LightGlue matching between keyframes: the second, independent trigger of the ColonSLAM loop.

Two matchers share one implementation: ``aliked+lightglue`` (default, the paper's) and
``xfeat+lighterglue`` (several times cheaper on a CPU). Both run through kornia on weights read
by file path from the installed wheels; nothing is downloaded and no wheel code is imported.

Each keyframe's features are extracted once (batched) and kept in a bounded memory cache keyed by
image content and extractor settings, optionally persisted on disk, so a second run over the same
sequence extracts nothing. Pair counts are not memoised here: a run never asks for a pair twice,
and runs that share pairs (a threshold sweep) pass a ``topo.store.MatchMemo``.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Sequence as Seq
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from colonslam.errors import ConfigError
from colonslam.features.cache import ArrayCache, image_digest
from colonslam.features.local import (
    ExtractorConfig,
    ExtractorName,
    LocalExtractor,
    LocalFeatures,
    default_device,
    load_checked,
    load_state,
)
from colonslam.io.model import Keyframe


@dataclass(frozen=True)
class MatcherSpec:
    extractor: ExtractorName
    weights: str  # key in colonslam.features.weights.WEIGHTS
    input_dim: int
    descriptor_dim: int
    n_layers: int
    num_heads: int


MATCHERS: dict[str, MatcherSpec] = {
    "aliked+lightglue": MatcherSpec("aliked", "aliked-lightglue", 128, 256, 9, 4),
    "xfeat+lighterglue": MatcherSpec("xfeat", "xfeat-lighterglue", 64, 96, 6, 1),
}


@dataclass
class MatcherConfig:
    threshold: int = 100  # th_LG: the same place when matches > threshold
    extractor: ExtractorConfig = field(default_factory=ExtractorConfig)
    depth_confidence: float = -1.0  # LightGlue early stopping; -1 = off (paper)
    width_confidence: float = -1.0  # LightGlue point pruning; -1 = off (paper)
    filter_threshold: float = 0.1  # match confidence LightGlue keeps (its default)
    cache_items: int = 4096  # keyframes whose features stay in memory


def lightglue_state(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename a released LightGlue state dict to kornia's module names.

    Releases name layers ``self_attn.{i}`` / ``cross_attn.{i}`` where kornia nests them as
    ``transformers.{i}.self_attn``; the XFeat file holds the extractor too, under ``extractor.``,
    and the matcher under ``matcher.``.
    """
    if any(k.startswith("matcher.") for k in state):
        state = {k[len("matcher."):]: v for k, v in state.items() if k.startswith("matcher.")}
    pattern = re.compile(r"^(self_attn|cross_attn)\.(\d+)\.")
    return {pattern.sub(r"transformers.\2.\1.", k): v for k, v in state.items()}


def build_lightglue(spec: MatcherSpec, config: MatcherConfig) -> torch.nn.Module:
    import kornia.feature as KF

    # flash stays True: kornia's Attention sets torch's CUDA flash switch process-wide from it,
    # and True is torch's own default; on a CPU it changes nothing.
    model = KF.LightGlue(features=None, input_dim=spec.input_dim, descriptor_dim=spec.descriptor_dim,
                         n_layers=spec.n_layers, num_heads=spec.num_heads, flash=True,
                         depth_confidence=config.depth_confidence, width_confidence=config.width_confidence,
                         filter_threshold=config.filter_threshold)
    load_checked(model, lightglue_state(load_state(spec.weights)), spec.weights, derived=("confidence_thresholds",))
    return model.eval()


class LightGlueMatcher:
    """The ``Matcher`` contract (colonslam/features/api.py): thread-safe, features cached per image.

    ``extractions`` counts images run through the extractor, ``pairs_matched`` LightGlue calls.
    """

    def __init__(self, name: str = "aliked+lightglue", config: MatcherConfig | None = None,
                 cache_dir: str | Path | None = None, device: torch.device | str | None = None):
        if name not in MATCHERS:
            raise ConfigError("matcher", f"unknown matcher {name!r} (known: {', '.join(MATCHERS)})")
        self.name = name
        self.config = config or MatcherConfig()
        self.threshold = self.config.threshold
        self.device = torch.device(device) if device is not None else default_device()
        self.spec = MATCHERS[name]
        self.extractor = LocalExtractor(self.spec.extractor, self.config.extractor, self.device)
        self.model = build_lightglue(self.spec, self.config).to(self.device)
        self.cache = ArrayCache(f"local-{self.spec.extractor}", self.config.cache_items, cache_dir)
        self.pairs_matched = 0
        self._extract_lock = threading.Lock()
        self._count_lock = threading.Lock()

    @property
    def extractions(self) -> int:
        return self.extractor.calls

    def feature_key(self, keyframe: Keyframe) -> str:
        return f"{image_digest(keyframe.image_path)}-{self.extractor.key}"

    def features(self, keyframes: Seq[Keyframe]) -> list[LocalFeatures]:
        """Features of each keyframe: from the cache, else extracted together in batches."""
        keys = [self.feature_key(kf) for kf in keyframes]
        found = {k: self.cache.get(k) for k in set(keys)}
        if any(v is None for v in found.values()):
            with self._extract_lock:  # one extraction per image even when threads race for it
                todo: dict[str, Keyframe] = {}
                for key, kf in zip(keys, keyframes):
                    if found[key] is None and key not in todo:
                        found[key] = self.cache.get(key)
                        if found[key] is None:
                            todo[key] = kf
                if todo:
                    images = [kf.load_image() for kf in todo.values()]
                    for key, feats in zip(todo, self.extractor.extract(images)):
                        arrays = feats.to_arrays()
                        self.cache.put(key, arrays)
                        found[key] = arrays
        return [LocalFeatures.from_arrays(found[k]) for k in keys]

    def match_features(self, a: LocalFeatures, b: LocalFeatures) -> np.ndarray:
        """(M, 2) indices of matched keypoints (into a, into b)."""
        with self._count_lock:
            self.pairs_matched += 1
        if len(a) == 0 or len(b) == 0:
            return np.zeros((0, 2), np.int64)
        data = {"image0": self._tensors(a), "image1": self._tensors(b)}
        with torch.inference_mode():
            out = self.model(data)
        return out["matches"][0].cpu().numpy().astype(np.int64)

    def _tensors(self, f: LocalFeatures) -> dict[str, torch.Tensor]:
        return {"keypoints": torch.from_numpy(f.keypoints).to(self.device)[None],
                "descriptors": torch.from_numpy(f.descriptors).to(self.device)[None],
                "image_size": torch.from_numpy(f.image_size).to(self.device)[None]}

    def match(self, a: Keyframe, b: Keyframe) -> tuple[LocalFeatures, LocalFeatures, np.ndarray]:
        """Both keyframes' features and their matches (for inspection and figures)."""
        fa, fb = self.features([a, b])
        return fa, fb, self.match_features(fa, fb)

    def count_matches(self, a: Keyframe, b: Keyframe) -> int:
        fa, fb = self.features([a, b])
        return len(self.match_features(fa, fb))


def load_matcher(name: str = "aliked+lightglue", config: MatcherConfig | None = None,
                 cache_dir: str | Path | None = None) -> LightGlueMatcher:
    """The matcher the SLAM loop uses; ``cache_dir`` persists features per sequence or map."""
    return LightGlueMatcher(name, config, cache_dir)
