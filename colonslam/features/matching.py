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
import torch.nn.functional as F

from colonslam.errors import ConfigError
from colonslam.features.cache import ArrayCache, image_digest
from colonslam.features.device import half_precision_ok, resolve_device
from colonslam.features.local import (
    ExtractorConfig,
    LocalExtractor,
    LocalFeatures,
    load_checked,
    load_state,
)
from colonslam.features.prefilter import PrefilterConfig, mutual_counts, screen
from colonslam.features.specs import MATCHERS, TH_LG, MatcherSpec
from colonslam.io.model import Keyframe
from colonslam.threads import parallel_map, workers


@dataclass
class MatcherConfig:
    threshold: int = TH_LG  # th_LG: the same place when matches > threshold
    extractor: ExtractorConfig = field(default_factory=ExtractorConfig)
    depth_confidence: float = -1.0  # LightGlue early stopping; -1 = off (paper)
    width_confidence: float = -1.0  # LightGlue point pruning; -1 = off (paper)
    filter_threshold: float = 0.1  # match confidence LightGlue keeps (its default)
    half: bool = True  # LightGlue in mixed precision on CUDA (never on a CPU: no fast fp16 kernels there)
    batch_pairs: int = 1  # pairs per LightGlue call in match_batch (see presets: more on a GPU)
    cache_items: int = 4096  # keyframes whose features stay in memory
    # Mutual-neighbour screen before LightGlue; off by default (the paper matches every pair).
    # Its bound's None fields take the matcher's measured values (MatcherSpec).
    prefilter: PrefilterConfig = field(default_factory=lambda: PrefilterConfig(enabled=False))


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


def _fused_cross_block():
    from kornia.feature.lightglue import CrossBlock

    class FusedCrossBlock(CrossBlock):
        """kornia's cross-attention with both directions through ``scaled_dot_product_attention``.

        On a CPU kornia materialises the (heads, M, N) similarity, a transposed copy and two
        softmaxes; the fused kernel does the same arithmetic without them, about 2x faster at
        2048 keypoints (counts identical on the pairs checked, outputs equal to ~1e-6). On CUDA
        it is what kornia itself runs.
        """

        def forward(self, x0: torch.Tensor, x1: torch.Tensor, mask: torch.Tensor | None = None):
            qk0, qk1, v0, v1 = (t.unflatten(-1, (self.heads, -1)).transpose(1, 2)
                                for t in (self.to_qk(x0), self.to_qk(x1), self.to_v(x0), self.to_v(x1)))
            m0 = F.scaled_dot_product_attention(qk0, qk1, v1, attn_mask=mask)
            m1 = F.scaled_dot_product_attention(qk1, qk0, v0,
                                                attn_mask=None if mask is None else mask.transpose(-1, -2))
            if mask is not None:
                m0, m1 = m0.nan_to_num(), m1.nan_to_num()
            m0, m1 = (self.to_out(t.transpose(1, 2).flatten(start_dim=-2)) for t in (m0, m1))
            return x0 + self.ffn(torch.cat([x0, m0], -1)), x1 + self.ffn(torch.cat([x1, m1], -1))

    return FusedCrossBlock


def build_lightglue(spec: MatcherSpec, config: MatcherConfig, mixed_precision: bool = False,
                    fused_attention: bool = True) -> torch.nn.Module:
    import kornia.feature as KF

    # flash stays True: kornia's Attention sets torch's CUDA flash switch process-wide from it,
    # and True is torch's own default; on a CPU it changes nothing.
    model = KF.LightGlue(features=None, input_dim=spec.input_dim, descriptor_dim=spec.descriptor_dim,
                         n_layers=spec.n_layers, num_heads=spec.num_heads, flash=True,
                         depth_confidence=config.depth_confidence, width_confidence=config.width_confidence,
                         filter_threshold=config.filter_threshold, mp=mixed_precision)
    if fused_attention:
        fused = _fused_cross_block()
        for layer in model.transformers:
            layer.cross_attn = fused(spec.descriptor_dim, spec.num_heads, flash=True)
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
        self.spec = MATCHERS[name]
        self.threshold = self.config.threshold
        self.device = resolve_device(device)
        self.extractor = LocalExtractor(self.spec.extractor, self.config.extractor, self.device)
        self.half = self.config.half and half_precision_ok(self.device)
        self.model = build_lightglue(self.spec, self.config, self.half).to(self.device)
        self.cache = ArrayCache(f"local-{self.spec.extractor}", self.config.cache_items, cache_dir)
        p = self.config.prefilter
        self.prefilter = PrefilterConfig(
            p.enabled, self.spec.prefilter_similarity if p.min_similarity is None else p.min_similarity,
            self.spec.prefilter_ratio if p.ratio is None else p.ratio)
        self.pairs_screened = 0
        self.pairs_matched = 0
        self._extract_lock = threading.Lock()
        self._count_lock = threading.Lock()

    def settings(self) -> dict:
        """The settings this matcher runs with (what map.json and benchmarks record)."""
        e, c = self.config.extractor, self.config
        return {"matcher": self.name, "max_keypoints": e.max_keypoints, "max_image_side": e.resize or 0,
                "th_lg": self.threshold, "prefilter": self.prefilter.enabled,
                "prefilter_similarity": self.prefilter.min_similarity, "prefilter_ratio": self.prefilter.ratio,
                "adaptive": c.depth_confidence > 0 or c.width_confidence > 0, "device": str(self.device),
                "fp16": self.half, "batch_pairs": c.batch_pairs}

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
                    images = parallel_map(Keyframe.load_image, list(todo.values()))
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

    def match_batch(self, pairs: Seq[tuple[LocalFeatures, LocalFeatures]]) -> list[np.ndarray]:
        """Matches of several pairs, as ``match_features`` gives them one by one.

        Pairs whose images hold the same numbers of keypoints (the usual case at a fixed top-k
        budget) run through LightGlue together, up to ``batch_pairs`` at a time; with the early
        stoppers off a batch gives each pair exactly its own result. Others run one at a time.
        With ``batch_pairs`` 1 (a CPU) every pair is its own call, and the CPU workers run them
        side by side (``threads.parallel_map``): the same results, in about 1/workers the time.
        """
        if self.config.batch_pairs <= 1:  # a CPU: one pair per call, the calls spread over the workers
            return parallel_map(lambda pair: self.match_features(*pair), pairs)
        out: list[np.ndarray | None] = [None] * len(pairs)
        groups: dict[tuple[int, int], list[int]] = {}
        for n, (a, b) in enumerate(pairs):
            if len(a) == 0 or len(b) == 0 or self.config.depth_confidence > 0 or self.config.width_confidence > 0:
                out[n] = self.match_features(a, b)
            else:
                groups.setdefault((len(a), len(b)), []).append(n)
        step = max(1, self.config.batch_pairs)
        for members in groups.values():
            for start in range(0, len(members), step):
                chunk = members[start:start + step]
                if len(chunk) == 1:
                    out[chunk[0]] = self.match_features(*pairs[chunk[0]])
                    continue
                with self._count_lock:
                    self.pairs_matched += len(chunk)
                data = {f"image{k}": {key: torch.cat([self._tensors(pairs[n][k])[key] for n in chunk])
                                      for key in ("keypoints", "descriptors", "image_size")} for k in (0, 1)}
                with torch.inference_mode():
                    found = self.model(data)["matches"]
                for n, m in zip(chunk, found):
                    out[n] = m.cpu().numpy().astype(np.int64)
        return out  # type: ignore[return-value]

    @property
    def pairs_at_once(self) -> int:
        """Pairs worth matching together: a GPU batch, else one per CPU worker."""
        return self.config.batch_pairs if self.config.batch_pairs > 1 else workers()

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

    def count_batch(self, pairs: Seq[tuple[Keyframe, Keyframe]]) -> list[int]:
        """``count_matches`` of several pairs, their LightGlue calls batched (``match_batch``)."""
        unique = {str(kf.image_path): kf for pair in pairs for kf in pair}
        feats = dict(zip(unique, self.features(list(unique.values()))))
        return [len(m) for m in self.match_batch([(feats[str(a.image_path)], feats[str(b.image_path)])
                                                  for a, b in pairs])]

    def screen_pairs(self, pairs: Seq[tuple[Keyframe, Keyframe]], threshold: int | None = None) -> list[int]:
        """Indices of the pairs that can still pass th_LG, most promising first (pre-filter).

        With the pre-filter off: every pair, in the given order. Features of every image are
        extracted (batched) here, and the mutual counts of each query image against all of its
        candidates come from one batched product.
        """
        threshold = self.threshold if threshold is None else threshold
        if not self.prefilter.enabled or not pairs:
            return list(range(len(pairs)))
        keys = [(self.feature_key(a), self.feature_key(b)) for a, b in pairs]
        unique = dict(zip((k for pair in keys for k in pair), (kf for pair in pairs for kf in pair)))
        feats = dict(zip(unique, self.features(list(unique.values()))))
        by_query: dict[str, list[int]] = {}
        for n, (a, _) in enumerate(keys):
            by_query.setdefault(a, []).append(n)
        def count(group: tuple[str, list[int]]) -> np.ndarray:
            key, members = group
            others = [feats[keys[n][1]].descriptors for n in members]
            return mutual_counts(feats[key].descriptors, others, self.prefilter.min_similarity, self.device)

        counts = np.zeros(len(pairs), np.int64)
        groups = list(by_query.items())
        for (_, members), found in zip(groups, parallel_map(count, groups)):
            counts[members] = found
        with self._count_lock:
            self.pairs_screened += len(pairs)
        return screen(counts, threshold, self.prefilter)


def load_matcher(name: str = "aliked+lightglue", config: MatcherConfig | None = None,
                 cache_dir: str | Path | None = None, device: torch.device | str | None = "auto") -> LightGlueMatcher:
    """The matcher the SLAM loop uses; ``cache_dir`` persists features per sequence or map."""
    return LightGlueMatcher(name, config, cache_dir, device)
