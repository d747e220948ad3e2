"""Configuration of the topological SLAM loop, with the paper's defaults (docs/algorithm.md).

Everything a run depends on lives here so that ``map.json`` can record it whole and a TOML file
or ``--set slam.m=3`` can change it (through ``colonslam.config.load_config``). An option left at
None is the profile's to decide; ``topo.settings.resolve`` decides it, once, for the whole run.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Literal

from colonslam.config import apply_overrides, at_least, load_config, one_of, within
from colonslam.errors import ConfigError
from colonslam.features.specs import MATCHERS as MATCHER_SPECS

MODES = ("full", "network", "retrieval", "lightglue", "voting")
SCORE_RULES = ("votes", "coverage")
ACCEPTANCES = ("best", "majority")
# The matchers' names (features/specs.py, torch-free): checked in every mode, so a typo is never
# recorded in a map.
MATCHERS = tuple(MATCHER_SPECS)
PROFILES = ("auto", "cpu", "gpu", "paper")  # colonslam.features.presets
Mode = Literal["full", "network", "retrieval", "lightglue", "voting"]


@dataclass
class SLAMConfig:
    mode: Mode = "full"
    prior: bool = True  # search only nodes within m hops of the previous position
    m: int = 5  # window radius in hops
    th_sim: float | None = None  # None: the scorer's calibrated threshold (0.95 in the paper)
    th_lg: int | None = None  # LightGlue: same place when matches > th_lg (None: the paper's, features.specs.TH_LG)
    top_k: int = 3  # a keyframe's score against a submap = mean of its top-k similarities
    # How keyframe scores become score_L: "votes" (the paper's: the most-voted node, median of its
    # votes) or "coverage" (a submap scores what coverage_fraction of the query's keyframes and of
    # its own reach; not the paper's: docs/algorithm.md, measured in docs/evaluation.md).
    score_rule: Literal["votes", "coverage"] = "votes"
    coverage_fraction: float = 0.7
    # LightGlue trigger: which images of the incoming submap and of each map submap are tried.
    lg_images: Literal["first_middle_last", "all"] = "first_middle_last"
    # At most this many nodes (best network candidates first) are verified by LightGlue per
    # submap in full/voting modes; None verifies the whole window as the paper does.
    lg_max_nodes: int | None = None
    # At most this many LightGlue image pairs per submap (every LightGlue mode; full/voting try the
    # most similar pairs first, lightglue alone its window order). None: the profile's budget
    # (cpu: 6; gpu and paper: none); 0: no cap, as in the paper.
    lg_max_pairs: int | None = None
    # At most this many candidate image pairs per submap reach the pre-filter and LightGlue, the
    # most similar by the scorer (full/voting; lightglue alone has no similarity and keeps all).
    # Bounds the cost of a window that holds most of the map. None: the profile's (cpu: 128;
    # gpu and paper: none); 0: no cap, as in the paper.
    lg_max_screened: int | None = None
    # Image pairs over th_lg one node needs for trigger a to fire (the paper: 1). One pair often
    # means only that the two submaps shared a strip of wall (consecutive submaps do); the cpu
    # profile asks for 2 (measured: docs/matching.md). None: the profile's.
    lg_min_pairs: int | None = None
    # Which node a trigger may localize a submap in: "best" (the paper's: the node of the image or
    # submap that triggered) or "majority" (place-level: the submap must also agree with most of the
    # node's submaps, each checked by L at place_th and, where L does not agree, by LightGlue on up to
    # check_pairs of its most similar image pairs; docs/algorithm.md). None: the profile's (paper:
    # best; cpu and gpu: majority).
    acceptance: str | None = None
    place_th: float | None = None  # a member agrees by L when its score_L exceeds this (None: th_sim)
    check_pairs: int = 2  # LightGlue image pairs tried per member that L does not confirm (0: L alone)
    # LightGlue where L is uncertain (not the paper's): when neither trigger fired and score_L lies
    # within lg_band below th_sim, the network's best nodes get band_pairs more LightGlue pairs, the
    # most similar ones not tried yet (0: off). Full mode only.
    lg_band: float = 0.0
    band_pairs: int = 6
    # voting (the public code's default rule): a node's votes = mean over query keyframes of the
    # fraction of the node's keyframes whose similarity exceeds th_sim.
    vote_threshold: float = 0.5
    vote_candidates: int = 5
    vote_lightglue: bool = True
    # Intra-submap covisibility filter: keep the largest mutually covisible keyframe set.
    covisibility_filter: bool = False
    covisibility_threshold: float | None = None  # None: th_sim
    # Map reuse: the state is lost after more than this many failures in a row.
    lost_after: int = 4
    # Scorer / matcher selection (the features package loads them). The profile picks the matcher,
    # keypoints, image size and pre-filter for the machine: auto (gpu with CUDA, else cpu), cpu,
    # gpu, or paper (the published settings). Each of the options below, when set, wins over it.
    profile: str = "auto"
    matcher: str | None = None  # aliked+lightglue | xfeat+lighterglue
    max_keypoints: int | None = None  # per image for LightGlue
    max_image_side: int | None = None  # long side of the images local features see (0: native size)
    prefilter: bool | None = None  # mutual-neighbour screen before LightGlue
    lg_adaptive: bool = False  # LightGlue's early stopping and point pruning (off in the paper)
    device: str = "auto"  # auto (CUDA when present) | cpu | cuda | cuda:N
    checkpoint: str | None = None  # network weights; None: the shipped ones
    cache_dir: str | None = None  # persist descriptors / features across runs

    def __post_init__(self) -> None:
        validate(self)

    @property
    def uses_network(self) -> bool:
        return self.mode in ("full", "network", "retrieval", "voting")

    @property
    def uses_lightglue(self) -> bool:
        return self.mode in ("full", "lightglue") or (self.mode == "voting" and self.vote_lightglue)

    @property
    def scorer_mode(self) -> str | None:
        if self.mode == "retrieval":
            return "retrieval"
        return "network" if self.uses_network else None

    def label(self) -> str:
        """Short human name, e.g. 'network+prior'."""
        return f"{self.mode}{'+prior' if self.prior else ''}"


def validate(config: SLAMConfig) -> None:
    """ConfigError (naming the option) for a value the loop cannot run with."""
    one_of(config, mode=MODES, profile=PROFILES, score_rule=SCORE_RULES)
    if config.matcher is not None:  # None: the profile's
        one_of(config, matcher=MATCHERS)
    if config.acceptance is not None:  # None: the profile's
        one_of(config, acceptance=ACCEPTANCES)
    at_least(config, m=0, top_k=1, th_lg=0, check_pairs=0, band_pairs=1, lg_max_nodes=1, lg_max_pairs=0, lg_max_screened=0, lg_min_pairs=1,
             vote_candidates=1, max_keypoints=1,
             max_image_side=0, lost_after=0)
    within(config, th_sim=(0.0, 1.0), coverage_fraction=(0.0, 1.0), place_th=(0.0, 1.0), lg_band=(0.0, 1.0))
    if not re.fullmatch(r"auto|cpu|cuda(:\d+)?", str(config.device)):
        raise ConfigError(None, f"device must be auto, cpu, cuda or cuda:N, got {config.device!r}")


def resolved_acceptance(config: SLAMConfig) -> str:
    """The acceptance rule a run uses: the config's, else the profile's (the paper's loop: best)."""
    if config.acceptance is not None:
        return config.acceptance
    return "best" if config.profile == "paper" else "majority"


def config_from_map(recorded: dict) -> SLAMConfig:
    """The SLAMConfig a map was built with (extra recorded keys such as th_sim_used are dropped).

    A map written by another version may record options this one refuses: it then runs with the
    defaults rather than fail, since the recorded configuration only seeds map reuse.
    """
    names = {f.name for f in dataclasses.fields(SLAMConfig)}
    try:
        return apply_overrides(SLAMConfig(), {k: v for k, v in recorded.items() if k in names}, source="map.json")
    except ConfigError:
        return SLAMConfig()


def config_for_reuse(recorded: dict) -> SLAMConfig:
    """A map's options with what its matcher profile resolved to made explicit (matcher, keypoints,
    image size, pre-filter, th_LG, pair budgets and rule), so that localizing into it later, on another
    machine or after a profile's defaults moved, verifies pairs as the map was built; ``--set`` still
    overrides. A map built without LightGlue, or by a version that did not record them, pins nothing."""
    config = config_from_map(recorded)
    settings = recorded.get("matcher_settings")
    if recorded.get("matcher_used") is None or not isinstance(settings, dict):
        return config
    resolved = {"matcher": settings.get("matcher"), "max_keypoints": settings.get("max_keypoints"),
                "max_image_side": settings.get("max_image_side"), "prefilter": settings.get("prefilter"),
                "th_lg": recorded.get("th_lg_used"), "lg_min_pairs": recorded.get("lg_min_pairs_used"),
                "lg_max_pairs": recorded.get("lg_max_pairs_used") or 0,
                "lg_max_screened": recorded.get("lg_max_screened_used") or 0}
    pins = {k: v for k, v in resolved.items() if getattr(config, k) is None and v is not None}
    try:
        return apply_overrides(config, pins, source="map.json")
    except ConfigError:
        return config


def slam_config(path: str | None = None, sets: list[str] | tuple[str, ...] = (), mode: str | None = None,
                no_prior: bool = False, base: SLAMConfig | None = None) -> SLAMConfig:
    """The options of ``colonslam run``: defaults (or ``base``) < TOML < ``--set`` < ``--mode`` / ``--no-prior``."""
    flags = {"--mode": {"mode": mode}, "--no-prior": {"prior": False if no_prior else None}}
    return load_config(base or SLAMConfig(), path, sets or (), table="slam", flags=flags)
