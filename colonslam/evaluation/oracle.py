"""Perfect-knowledge localizers: the simulator's ground truth as the place scorer and as the matcher.

Before a model or a threshold is blamed, the measurement has to pass: fed the ground truth, the
ColonSLAM loop must rebuild the labelled places (precision and recall near 1 under the paper's
protocol). ``GroundTruthScorer`` satisfies the ``PlaceScorer`` contract and ``GroundTruthMatcher``
the ``Matcher`` contract, so the loop cannot tell them from L and LightGlue; ``ceiling`` runs every
loop variant with them, optionally with noise added to the scores, to show how close to the labels
a localizer of a given quality can get.

Two levels of knowledge:
- ``submap``: every keyframe pair scores the wall overlap of the two submaps (the pair relation
  itself, what covisible_pairs.csv holds); the matcher fires when the two submaps are covisible.
- ``keyframe``: a keyframe pair scores the overlap of the wall the two images saw (what an ideal
  image-level network could know); the matcher fires as the real matcher does for that overlap:
  with the pass rate of th_LG measured against keyframe overlap (``PASS_RATE``), drawn once per
  image pair, so a pair that shares only a little wall rarely passes, as with LightGlue.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Callable
from collections.abc import Sequence as Seq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from colonslam.errors import ConfigError, SequenceError
from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.evaluation.tables import format_value, table1_variants
from colonslam.features.specs import TH_LG
from colonslam.io.model import Keyframe, Sequence
from colonslam.sim.groundtruth import (
    GroundTruth,
    keyframe_covisibility,
    read_ground_truth,
)
from colonslam.topo.config import SLAMConfig
from colonslam.topo.settings import resolve, unbudgeted
from colonslam.topo.slam import map_sequence

Level = Literal["submap", "keyframe"]
LEVELS = ("submap", "keyframe")

# How often XFeat + LighterGlue (the cpu profile: 1024 keypoints, 640 px, the pre-filter) gives more
# than th_LG (TH_LG) matches for an image pair, by the overlap coefficient of the wall the two images
# saw: (lower bound of the overlap bin, pass rate). Measured by ``bench/covisibility.py`` on 5825
# first/middle/last image pairs of the submap pairs sharing wall (and a 5 % sample of the others) in
# three held-out simulated colons (docs/evaluation.md); the image-level LightGlue oracle fires at
# these rates.
PASS_RATE = ((0.0, 0.005), (0.5, 0.03), (0.6, 0.07), (0.7, 0.15), (0.8, 0.29))


@dataclass
class Knowledge:
    """The ground truth of one simulated sequence, indexed by keyframe."""

    index: dict[tuple[str, str], int]  # (submap folder, image name) -> keyframe index
    submap_of: np.ndarray  # (K,) submap id per keyframe
    submap_overlap: np.ndarray  # (S, S) the place relation
    keyframe_overlap: np.ndarray  # (K, K) wall the two images saw in common
    place_threshold: float
    keyframe_threshold: float

    @classmethod
    def from_ground_truth(cls, truth: GroundTruth) -> Knowledge:
        index = {(k["submap_name"], k["image"]): i for i, k in enumerate(truth.keyframes)}
        cells = truth.keyframe_cells()
        if len(cells) != len(truth.keyframes):
            raise SequenceError(truth.root, f"{len(cells)} keyframe cell records for {len(truth.keyframes)} keyframes")
        return cls(index, np.array([k["submap"] for k in truth.keyframes]), truth.covisibility,
                   keyframe_covisibility(cells), truth.place_threshold, truth.keyframe_threshold)

    def keyframe_index(self, keyframe: Keyframe) -> int:
        key = (keyframe.image_path.parent.parent.name, keyframe.image_path.name)
        if key not in self.index:
            raise SequenceError(keyframe.image_path, "keyframe is not in the simulator's ground truth")
        return self.index[key]

    def scores(self, level: Level) -> np.ndarray:
        """(K, K) what a perfect localizer at ``level`` would answer for every keyframe pair."""
        if level == "submap":
            return self.submap_overlap[self.submap_of][:, self.submap_of]
        return self.keyframe_overlap


def pair_noise(num_keyframes: int, sigma: float, seed: int = 0) -> np.ndarray:
    """A fixed Gaussian error per ordered keyframe pair: the same pair always gets the same error."""
    if sigma <= 0:
        return np.zeros((num_keyframes, num_keyframes), np.float32)
    return np.random.default_rng(seed).normal(0.0, sigma, (num_keyframes, num_keyframes)).astype(np.float32)


class GroundTruthScorer:
    """The ``PlaceScorer`` contract answered from the ground truth (plus optional noise)."""

    def __init__(self, knowledge: Knowledge, level: Level = "submap", noise: float = 0.0, seed: int = 0):
        if level not in LEVELS:
            raise ValueError(f"level must be one of {LEVELS}, got {level!r}")
        self.knowledge = knowledge
        self.level = level
        self.name = f"ground-truth-{level}" + (f"-noise{noise:g}" if noise else "")
        self.threshold = knowledge.place_threshold if level == "submap" else knowledge.keyframe_threshold
        table = knowledge.scores(level).astype(np.float32)
        self.table = np.clip(table + pair_noise(len(table), noise, seed), 0.0, 1.0)

    def describe(self, keyframes: Seq[Keyframe]) -> np.ndarray:
        return np.array([[self.knowledge.keyframe_index(kf)] for kf in keyframes], np.float32).reshape(-1, 1)

    def similarity(self, query: np.ndarray, reference: np.ndarray) -> np.ndarray:
        q = np.asarray(query, np.int64).reshape(-1)
        r = np.asarray(reference, np.int64).reshape(-1)
        return self.table[np.ix_(q, r)]


def pass_rate(overlap: float, rates: Seq[tuple[float, float]] = PASS_RATE) -> float:
    """The measured rate at which an image pair with this wall overlap passes th_LG."""
    rate = 0.0
    for lower, value in rates:
        if overlap >= lower:
            rate = value
    return rate


class GroundTruthMatcher:
    """The ``Matcher`` contract answered from the ground truth: th_LG + 1 matches or none.

    ``submap``: the pair's two submaps are covisible (the place relation). ``keyframe``: the pair
    passes as often as the real matcher does at the wall overlap the two images share (``rates``,
    default ``PASS_RATE``), decided once per image pair by a seeded draw.
    """

    def __init__(self, knowledge: Knowledge, level: Level = "submap", threshold: int = TH_LG,
                 rates: Seq[tuple[float, float]] = PASS_RATE, seed: int = 0):
        if level not in LEVELS:
            raise ValueError(f"level must be one of {LEVELS}, got {level!r}")
        self.knowledge = knowledge
        self.level = level
        self.name = f"ground-truth-{level}"
        self.threshold = threshold
        self.rates = tuple(rates)
        self.pairs_matched = 0
        n = len(knowledge.submap_of)
        self._draw = np.random.default_rng(seed).random((n, n)) if level == "keyframe" else None

    def same(self, a: Keyframe, b: Keyframe) -> bool:
        k = self.knowledge
        i, j = k.keyframe_index(a), k.keyframe_index(b)
        if self.level == "submap":
            return k.submap_overlap[k.submap_of[i], k.submap_of[j]] >= k.place_threshold
        return bool(self._draw[i, j] < pass_rate(float(k.keyframe_overlap[i, j]), self.rates))

    def count_matches(self, a: Keyframe, b: Keyframe) -> int:
        self.pairs_matched += 1
        return self.threshold + 1 if self.same(a, b) else 0


def pair_auc(scores: np.ndarray, positive: np.ndarray, negative: np.ndarray) -> float:
    """Probability that a random positive pair outscores a random negative one (ties count half)."""
    pos, neg = np.sort(scores[positive]), np.sort(scores[negative])
    if len(pos) == 0 or len(neg) == 0:
        return math.nan
    below = np.searchsorted(neg, pos, side="left")
    equal = np.searchsorted(neg, pos, side="right") - below
    return float((below + 0.5 * equal).sum() / (len(pos) * len(neg)))


@dataclass(frozen=True)
class CeilingVariant:
    label: str
    mode: str
    prior: bool
    level: Level = "submap"


# The Table 1 rows a perfect scorer or matcher can change (not retrieval's: it has no L), knowing the
# place relation; then the image-level ones, knowing only which wall each image saw.
CEILING_VARIANTS = (
    *(CeilingVariant(v.label, v.mode, v.prior) for v in
      table1_variants("network", "network+prior", "lightglue", "lightglue+prior", "full+prior")),
    CeilingVariant("L per image (network)", "network", False, "keyframe"),
    CeilingVariant("  + prior", "network", True, "keyframe"),
    CeilingVariant("LightGlue per image", "lightglue", False, "keyframe"),
    CeilingVariant("  + prior + LightGlue per image (full)", "full", True, "keyframe"),
)


@dataclass
class CeilingRow:
    variant: CeilingVariant
    sequence: str
    noise: float
    auc: float  # keyframe-pair AUC of the noisy scores (same place vs not): how good such an L is
    th_sim: float | None  # the threshold that scored best (None: LightGlue alone)
    evaluation: Evaluation
    nodes: int

    @property
    def key(self) -> str:
        return f"{self.variant.level}/{self.variant.mode}{'+prior' if self.variant.prior else ''}"


@dataclass
class CeilingResult:
    rows: list[CeilingRow] = field(default_factory=list)


def place_pairs(knowledge: Knowledge, labels) -> tuple[np.ndarray, np.ndarray]:
    """Keyframe pairs of different submaps in one labelled place (positive) and in none (negative)."""
    sub = knowledge.submap_of
    ids = np.arange(int(sub.max()) + 1 if len(sub) else 0)
    same = np.array([[labels.covisible(int(a), int(b)) for b in ids] for a in ids], bool).reshape(len(ids), -1)
    positive = same[sub][:, sub]
    negative = ~positive & (sub[:, None] != sub[None, :])
    return positive, negative


def threshold_grid(exact: float) -> list[float]:
    """Where the best threshold is searched: just below the exact one first, then a coarse grid."""
    return [max(exact - 1e-6, 0.0)] + [round(x, 2) for x in np.arange(0.05, 1.0, 0.05)]


def run_loop(sequence: Sequence, config: SLAMConfig, scorer, matcher) -> tuple[Evaluation, int]:
    tmap = map_sequence(sequence, config, scorer if config.uses_network else None,
                        matcher if config.uses_lightglue else None)
    return evaluate_nodes(tmap.nodes, sequence.labels), len(tmap.nodes)


def _better(a: Evaluation, b: Evaluation | None) -> bool:
    if b is None:
        return True
    fa, fb = (-1.0 if math.isnan(x) else x for x in (a.f05, b.f05))
    return fa > fb


def ceiling(sequence: Sequence, base: SLAMConfig | None = None, noises: Seq[float] = (0.0,),
            variants: Seq[CeilingVariant] = CEILING_VARIANTS, seed: int = 0,
            on_row: Callable[[CeilingRow], None] | None = None, knowledge: Knowledge | None = None) -> CeilingResult:
    """Every variant of the loop with the ground truth as L and as LightGlue, at each noise level.

    Rows with a scorer report the threshold that scores best (the exact one first: with exact
    submap knowledge that is the place threshold itself), so a row is the best that such a
    localizer can do, not the result of a threshold nobody tuned. ``knowledge``: the ground truth
    of a sequence that does not carry its own (default: read from the sequence's ground_truth/).
    """
    if sequence.labels is None:
        raise SequenceError(Path(sequence.root) / "labels.txt", "the ceiling needs ground-truth labels")
    knowledge = knowledge or Knowledge.from_ground_truth(read_ground_truth(sequence.root))
    base = base or SLAMConfig()
    positive, negative = place_pairs(knowledge, sequence.labels)
    result = CeilingResult()
    for noise in noises:
        for variant in variants:
            if variant.mode == "lightglue" and noise:
                continue  # the matcher is exact: noise on the scorer does not reach this row
            scorer = GroundTruthScorer(knowledge, variant.level, noise, seed)
            # the exact matcher is asked every pair: a ceiling measures the rules, not a profile's budgets
            config = dataclasses.replace(base, mode=variant.mode, prior=variant.prior, **unbudgeted(base))
            matcher = GroundTruthMatcher(knowledge, variant.level, resolve(config, scorer=scorer).th_lg)
            best, best_th, nodes = None, None, 0
            for th in threshold_grid(scorer.threshold) if config.uses_network else [None]:
                evaluation, n = run_loop(sequence, dataclasses.replace(config, th_sim=th), scorer, matcher)
                if _better(evaluation, best):
                    best, best_th, nodes = evaluation, th, n
            row = CeilingRow(variant, sequence.name, float(noise), pair_auc(scorer.table, positive, negative),
                             best_th, best, nodes)
            result.rows.append(row)
            if on_row is not None:
                on_row(row)
    return result


def scorer_ceiling(sequence: Sequence, base: SLAMConfig | None = None, level: Level = "submap") -> Evaluation:
    """L + prior with the ground truth as L at ``level``, at its best threshold.

    ``submap`` knows the place relation itself; ``keyframe`` knows only which wall each image saw,
    which is all that an image-pair network like L could ever learn. The second is the bound an L
    has to be judged against: two submaps of different places that share a stretch of wall look,
    image by image, like one place.
    """
    variant = CeilingVariant(f"ceiling ({level})", "network", True, level)
    return ceiling(sequence, base, (0.0,), (variant,)).rows[0].evaluation


CEILING_ROWS = (("ceiling: ground truth as L, + prior", "submap"),
                ("ceiling: image-level ground truth as L, + prior", "keyframe"))


def parse_noises(text: str) -> list[float]:
    """``--noise``: comma-separated noise levels in [0, 1]."""
    try:
        noises = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise ConfigError("--noise", f"expected comma-separated numbers, got {text!r}") from None
    if not noises or any(not 0 <= n <= 1 for n in noises):
        raise ConfigError("--noise", f"noise levels must be in [0, 1], got {text!r}")
    return noises


CEILING_HEADER = ["Ground truth as", "Sequence", "Noise", "AUC", "th_sim", "Nodes", "P", "R", "F0.5"]
CEILING_CSV_FIELDS = ["variant", "sequence", "noise", "pair_auc", "th_sim", "nodes", "TP", "FP", "TN", "FN",
                      "precision", "recall", "f05"]


def ceiling_table(rows: Seq[CeilingRow]) -> list[list[str]]:
    """The printed table's rows (header: ``CEILING_HEADER``)."""
    body = []
    for row in rows:
        s = row.evaluation.summary()
        th = "–" if row.th_sim is None else f"{row.th_sim:.2f}"
        body.append([row.variant.label, row.sequence, f"{row.noise:g}", format_value(row.auc, 3), th,
                     str(row.nodes), *(format_value(s[k], 3) for k in ("precision", "recall", "f05"))])
    return body


def ceiling_csv(rows: Seq[CeilingRow]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CEILING_CSV_FIELDS)
    for row in rows:
        s = row.evaluation.summary()
        writer.writerow([row.key, row.sequence, row.noise, row.auc, row.th_sim, row.nodes, s["TP"], s["FP"], s["TN"],
                         s["FN"], s["precision"], s["recall"], s["f05"]])
    return buffer.getvalue()
