"""The paper's Table 1: every method variant on every labelled sequence, P/R and runtime.

Per-keyframe work (global descriptors, local features) is done once per sequence before any row
is timed and reported on its own line, so each row's runtime is the loop's own cost with warm
caches, comparable across rows. No pair result is shared between rows.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from colonslam.errors import SequenceError
from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.io.model import Sequence
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import TopologicalMap
from colonslam.topo.scoring import sample_indices
from colonslam.topo.slam import map_sequence


@dataclass(frozen=True)
class Variant:
    label: str  # as printed in the table (indented "+ prior" rows read like the paper's)
    mode: str
    prior: bool

    @property
    def key(self) -> str:
        return f"{self.mode}{'+prior' if self.prior else ''}"


TABLE1 = (
    Variant("Retrieval (cosine)", "retrieval", False),
    Variant("  + prior", "retrieval", True),
    Variant("LightGlue", "lightglue", False),
    Variant("  + prior", "lightglue", True),
    Variant("L (network)", "network", False),
    Variant("  + prior", "network", True),
    Variant("  + prior + LightGlue (full)", "full", True),
)

# The paper's Table 1 on real Endomapper data (GPU), mean of Seq_027 and Seq_035 (DESIGN.md §5).
PAPER = {("lightglue", False): (0.95, 0.39, "~56 min"), ("lightglue", True): (None, None, "~11 min"),
         ("network", True): (0.94, 0.64, "~50 s"), ("full", True): (0.90, 0.70, "~25 min")}


@dataclass
class Row:
    variant: Variant
    sequence: str
    submaps: int
    evaluation: Evaluation
    runtime_s: float
    latencies_ms: list[float]
    nodes: int

    @property
    def median_ms(self) -> float:
        return float(np.median(self.latencies_ms)) if self.latencies_ms else math.nan

    @property
    def p95_ms(self) -> float:
        return float(np.percentile(self.latencies_ms, 95)) if self.latencies_ms else math.nan


@dataclass
class AblationResult:
    rows: list[Row]
    sequences: list[str]
    variants: list[Variant]
    warmup_s: dict[str, float]  # sequence -> seconds spent describing / extracting before timing

    def cell(self, variant: Variant, sequence: str) -> Row | None:
        return next((r for r in self.rows if r.variant == variant and r.sequence == sequence), None)

    def mean(self, variant: Variant) -> tuple[float, float, float, float]:
        """Mean over sequences of (P, R, F0.5, runtime s); NaN precision rows are skipped for P."""
        rows = [r for r in self.rows if r.variant == variant]
        def avg(values):
            values = [v for v in values if not math.isnan(v)]
            return float(np.mean(values)) if values else math.nan
        return (avg([r.evaluation.precision for r in rows]), avg([r.evaluation.recall for r in rows]),
                avg([r.evaluation.f05 for r in rows]), avg([r.runtime_s for r in rows]))


def variant_config(base: SLAMConfig, variant: Variant) -> SLAMConfig:
    return dataclasses.replace(base, mode=variant.mode, prior=variant.prior)


def warm_up(sequence: Sequence, scorers: list, matcher, lg_images: str) -> float:
    """Describe every keyframe with every scorer and extract the LightGlue images' features."""
    start = time.perf_counter()
    keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
    for scorer in scorers:
        scorer.describe(keyframes)
    if matcher is not None:
        sampled = [s.keyframes[i] for s in sequence.submaps for i in sample_indices(len(s.keyframes), lg_images)]
        features = getattr(matcher, "features", None)
        if callable(features):
            features(sampled)
    return time.perf_counter() - start


def run_variant(sequence: Sequence, config: SLAMConfig, scorer, matcher) -> tuple[TopologicalMap, list[float], float]:
    """One row's map, per-submap latencies (ms) and total runtime (s)."""
    start = time.perf_counter()
    tmap = map_sequence(sequence, config, scorer, matcher)
    return tmap, [d.elapsed_ms for d in tmap.decisions], time.perf_counter() - start


def row_from_map(variant: Variant, sequence: Sequence, tmap: TopologicalMap) -> Row:
    """A row rebuilt from a saved map: its decisions hold every per-submap time."""
    latencies = [d.elapsed_ms for d in tmap.decisions]
    return Row(variant, sequence.name, len(sequence), evaluate_nodes(tmap.nodes, sequence.labels),
               sum(latencies) / 1000.0, latencies, len(tmap.nodes))


def run_ablation(sequences: list[Sequence], base: SLAMConfig, models, variants=TABLE1,
                 on_row: Callable[[Row], None] | None = None,
                 on_map: Callable[[Variant, Sequence, TopologicalMap], None] | None = None,
                 reuse: Callable[[Variant, Sequence, SLAMConfig], TopologicalMap | None] | None = None,
                 warmup_known: dict[str, float] | None = None) -> AblationResult:
    """``reuse`` may hand back a row's map from an earlier run with the same configuration (the
    row is then scored, not re-run); ``warmup_known`` gives those sequences' extraction times."""
    for sequence in sequences:
        if sequence.labels is None:
            raise SequenceError(sequence.root / "labels.txt", "the ablation needs ground-truth labels")
    rows: list[Row] = []
    warmup: dict[str, float] = {}
    needed = [variant_config(base, v) for v in variants]
    scorer_modes = sorted({c.scorer_mode for c in needed if c.scorer_mode})
    uses_matcher = any(c.uses_lightglue for c in needed)
    for sequence in sequences:
        saved = {v: reuse(v, sequence, c) if reuse is not None else None for v, c in zip(variants, needed)}
        if all(m is not None for m in saved.values()) and sequence.name in (warmup_known or {}):
            warmup[sequence.name] = warmup_known[sequence.name]
        else:
            scorers = [models.scorer(mode) for mode in scorer_modes]
            warmup[sequence.name] = warm_up(sequence, scorers, models.matcher() if uses_matcher else None,
                                            base.lg_images)
        for variant, config in zip(variants, needed):
            if saved[variant] is not None:
                row = row_from_map(variant, sequence, saved[variant])
                rows.append(row)
                if on_row is not None:
                    on_row(row)
                continue
            scorer, matcher = models.for_config(config)
            tmap, latencies, runtime = run_variant(sequence, config, scorer, matcher)
            row = Row(variant, sequence.name, len(sequence), evaluate_nodes(tmap.nodes, sequence.labels),
                      runtime, latencies, len(tmap.nodes))
            rows.append(row)
            if on_map is not None:
                on_map(variant, sequence, tmap)
            if on_row is not None:
                on_row(row)
    return AblationResult(rows, [s.name for s in sequences], list(variants), warmup)


def _fmt(value: float, digits: int = 2) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _runtime(seconds: float) -> str:
    if math.isnan(seconds):
        return "–"
    return f"{seconds:.1f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def table_rows(result: AblationResult) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the printed table: P/R per sequence, mean P/R/F0.5, mean runtime."""
    header = ["Method"]
    for name in result.sequences:
        header += [f"{name} P", f"{name} R"]
    header += ["Mean P", "Mean R", "Mean F0.5", "Runtime / seq"]
    body = []
    for variant in result.variants:
        line = [variant.label]
        for name in result.sequences:
            row = result.cell(variant, name)
            line += [_fmt(row.evaluation.precision), _fmt(row.evaluation.recall)] if row else ["", ""]
        p, r, f, t = result.mean(variant)
        line += [_fmt(p), _fmt(r), _fmt(f), _runtime(t)]
        body.append(line)
    return header, body


def to_markdown(result: AblationResult, machine: str = "") -> str:
    header, body = table_rows(result)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(cell.replace("  + ", "+ ") for cell in line) + " |" for line in body]
    warm = ", ".join(f"{k}: {_runtime(v)}" for k, v in result.warmup_s.items())
    lines += ["", f"Runtime: the loop per sequence with descriptors and local features already extracted "
                  f"(extraction, once per sequence: {warm}){'; ' + machine if machine else ''}."]
    return "\n".join(lines) + "\n"


CSV_FIELDS = ["method", "mode", "prior", "sequence", "submaps", "nodes", "TP", "FP", "TN", "FN", "precision",
              "recall", "f05", "runtime_s", "median_ms", "p95_ms"]


def to_csv(result: AblationResult) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for row in result.rows:
        ev = row.evaluation
        writer.writerow({"method": row.variant.key, "mode": row.variant.mode, "prior": row.variant.prior,
                         "sequence": row.sequence, "submaps": row.submaps, "nodes": row.nodes, "TP": ev.tp,
                         "FP": ev.fp, "TN": ev.tn, "FN": ev.fn, "precision": _fmt(ev.precision, 4),
                         "recall": _fmt(ev.recall, 4), "f05": _fmt(ev.f05, 4), "runtime_s": f"{row.runtime_s:.3f}",
                         "median_ms": f"{row.median_ms:.1f}", "p95_ms": f"{row.p95_ms:.1f}"})
    for variant in result.variants:
        p, r, f, t = result.mean(variant)
        writer.writerow({"method": variant.key, "mode": variant.mode, "prior": variant.prior,
                         "sequence": "mean", "precision": _fmt(p, 4), "recall": _fmt(r, 4), "f05": _fmt(f, 4),
                         "runtime_s": f"{t:.3f}"})
    return buffer.getvalue()
