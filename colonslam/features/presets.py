"""Matcher settings per machine: the paper's, and what fits a laptop CPU or a GPU.

``paper`` is the published setting (ALIKED + LightGlue, 2048 keypoints, long side 1024 px,
th_LG = 100 (every profile's), every candidate pair matched, no early stopping). ``cpu`` is what keeps a run near
real time on two CPU cores: XFeat + LighterGlue with 1024 keypoints at a 640-px long side, the
mutual-neighbour pre-filter, at most 6 LightGlue pairs per submap (the most promising ones), and
two pairs over th_LG for a node, not one (one often means only a shared strip of wall; measured by
bench/place_rule.py, docs/matching.md).
``gpu`` keeps the paper's features and matches every pair, batched (the pre-filter's bound is
measured for XFeat only, so it stays off for ALIKED). ``auto`` picks ``gpu`` when CUDA is
present, else ``cpu``. Any setting given explicitly wins over the profile's. The pre-filter bound
was measured at the cpu profile's settings (``MatcherSpec`` in specs.py; docs/matching.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from colonslam.errors import ConfigError
from colonslam.features.local import ExtractorConfig
from colonslam.features.prefilter import PrefilterConfig
from colonslam.features.specs import MATCHERS, TH_LG


@dataclass(frozen=True)
class Preset:
    matcher: str
    max_keypoints: int
    resize: int | None  # long side in pixels; None: native size
    prefilter: bool
    batch_pairs: int = 1  # LightGlue pairs per call
    max_pairs: int | None = None  # LightGlue pairs tried per submap (None: every candidate pair)
    min_pairs: int = 1  # image pairs over th_LG one node needs (the paper: 1)
    max_screened: int | None = None  # candidate pairs per submap, most similar first (None: all)


PRESETS: dict[str, Preset] = {
    "paper": Preset("aliked+lightglue", 2048, 1024, prefilter=False),
    "cpu": Preset("xfeat+lighterglue", 1024, 640, prefilter=True, max_pairs=6, min_pairs=2, max_screened=128),
    "gpu": Preset("aliked+lightglue", 2048, 1024, prefilter=False, batch_pairs=8),
}
PROFILES = ("auto", *PRESETS)


@dataclass(frozen=True)
class MatcherSettings:
    """What a run's LightGlue trigger actually uses, and why (printed and kept in map.json)."""

    profile: str  # the preset the settings start from
    reason: str  # e.g. "auto: no CUDA device"
    matcher: str
    config: object  # MatcherConfig
    device: torch.device
    # the loop's LightGlue budgets under this profile (topo.settings puts them in the run's settings)
    max_pairs: int | None  # pairs per submap; None: every candidate pair
    min_pairs: int  # pairs over th_LG one node needs
    max_screened: int | None  # candidate pairs per submap, most similar first; None: all

    @property
    def th_lg(self) -> int:
        return self.config.threshold

    def describe(self) -> str:
        e = self.config.extractor
        size = f"{e.resize} px" if e.resize else "native size"
        adaptive = ", adaptive LightGlue" if self.config.depth_confidence > 0 else ""
        cap = f"at most {self.max_pairs}" if self.max_pairs else "all"
        screened = f", the {self.max_screened} most similar pairs screened" if self.max_screened else ""
        need = f", a node needs {self.min_pairs} pairs over th_LG" if self.min_pairs > 1 else ""
        return (f"profile {self.profile} ({self.reason}): {self.matcher}, {e.max_keypoints} keypoints, {size}, "
                f"th_LG {self.th_lg}, pre-filter {'on' if self.config.prefilter.enabled else 'off'}, "
                f"{cap} LightGlue pairs per submap{screened}{need}{adaptive}")

    def to_dict(self) -> dict:
        e = self.config.extractor
        return {"profile": self.profile, "matcher": self.matcher, "max_keypoints": e.max_keypoints,
                "max_image_side": e.resize or 0, "th_lg": self.th_lg, "prefilter": self.config.prefilter.enabled,
                "adaptive": self.config.depth_confidence > 0, "max_pairs": self.max_pairs,
                "min_pairs": self.min_pairs, "max_screened": self.max_screened,
                "device": str(self.device)}


def resolve_profile(profile: str, device: torch.device) -> tuple[str, str]:
    """(preset name, why): ``auto`` follows the device."""
    if profile == "auto":
        return ("gpu", "auto: CUDA device") if device.type == "cuda" else ("cpu", "auto: no CUDA device")
    if profile not in PRESETS:
        raise ConfigError("profile", f"unknown profile {profile!r} (use one of {', '.join(PROFILES)})")
    return profile, "chosen"


def matcher_settings(profile: str, device: torch.device, matcher: str | None = None,
                     max_keypoints: int | None = None, max_image_side: int | None = None,
                     prefilter: bool | None = None, adaptive: bool = False, th_lg: int | None = None,
                     max_pairs: int | None = None, min_pairs: int | None = None,
                     max_screened: int | None = None) -> MatcherSettings:
    """The profile's settings with every explicitly given one put over them (``max_pairs`` and
    ``max_screened`` 0: no cap; ``th_lg`` None: the paper's TH_LG, which every profile keeps)."""
    from colonslam.features.matching import MatcherConfig

    name, reason = resolve_profile(profile, device)
    p = PRESETS[name]
    chosen = matcher or p.matcher
    if chosen not in MATCHERS:
        raise ConfigError("matcher", f"unknown matcher {chosen!r} (known: {', '.join(MATCHERS)})")
    side = p.resize if max_image_side is None else (max_image_side or None)
    config = MatcherConfig(
        threshold=TH_LG if th_lg is None else th_lg,
        extractor=ExtractorConfig(max_keypoints=max_keypoints or p.max_keypoints, resize=side),
        prefilter=PrefilterConfig(enabled=p.prefilter if prefilter is None else prefilter,
                                  min_similarity=MATCHERS[chosen].prefilter_similarity,
                                  ratio=MATCHERS[chosen].prefilter_ratio),
        batch_pairs=p.batch_pairs)
    if adaptive:
        config = dataclasses.replace(config, depth_confidence=0.95, width_confidence=0.99)
    return MatcherSettings(name, reason, chosen, config, device,
                           max_pairs=p.max_pairs if max_pairs is None else (max_pairs or None),
                           min_pairs=p.min_pairs if min_pairs is None else min_pairs,
                           max_screened=p.max_screened if max_screened is None else (max_screened or None))


def matcher_config(preset: str, adaptive: bool = False):
    """The MatcherConfig of a preset (``adaptive``: LightGlue's early stoppers on)."""
    return matcher_settings(preset, torch.device("cpu"), adaptive=adaptive).config
