"""What each LightGlue matcher is, as plain data: no torch, so that checking a configuration
(``topo.config``) reads the same table the matcher is built from without loading a model stack.

``TH_LG`` is the paper's trigger threshold: an image pair shows the same place when LightGlue finds
more than this many matches. It is written here only: both matchers and every profile use it (XFeat's
own value is not calibrated), and ``--set th_lg=N`` replaces it for a run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

TH_LG = 100
ExtractorName = Literal["aliked", "xfeat"]


@dataclass(frozen=True)
class MatcherSpec:
    extractor: ExtractorName
    weights: str  # key in colonslam.features.weights.WEIGHTS
    input_dim: int
    descriptor_dim: int
    n_layers: int
    num_heads: int
    # The pre-filter's bound: mutual neighbours above this cosine must number >= ratio * th_LG.
    # XFeat's was measured at the cpu profile's settings (bench/trigger.py, docs/matching.md): on
    # simulated and real keyframes no LightGlue-accepted pair had fewer than 51 such neighbours
    # (0.51 * th_LG); the bound 0.4 keeps a margin below that for pairs not in the sample.
    # ALIKED's is not measured: no profile turns its pre-filter on.
    prefilter_similarity: float
    prefilter_ratio: float


MATCHERS: dict[str, MatcherSpec] = {
    "aliked+lightglue": MatcherSpec("aliked", "aliked-lightglue", 128, 256, 9, 4,
                                    prefilter_similarity=0.8, prefilter_ratio=0.5),
    "xfeat+lighterglue": MatcherSpec("xfeat", "xfeat-lighterglue", 64, 96, 6, 1,
                                     prefilter_similarity=0.8, prefilter_ratio=0.4),
}
