"""The ablation table: its rows (the paper's Table 1 variants), printed, as Markdown and as CSV."""

from __future__ import annotations

import csv
import io
import math
import platform
from collections.abc import Iterable
from collections.abc import Sequence as Seq
from dataclasses import dataclass

import numpy as np

from colonslam.errors import ConfigError
from colonslam.evaluation.metrics import Evaluation
from colonslam.threads import usable_cores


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

TABLE1_BY_KEY = {v.key: v for v in TABLE1}


def table1_variants(*keys: str) -> tuple[Variant, ...]:
    """The Table 1 rows of ``keys`` in the order given (a bench or the ceiling may print its own
    selection in its own order); ``select_variants`` is the user-facing ``--rows``."""
    return tuple(TABLE1_BY_KEY[k] for k in keys)


# The paper's own Table 1 (real Endomapper sequences, on a GPU, mean of two sequences): (P, R, runtime)
# by (mode, prior), for tables that print them beside ours (bench/accuracy.py).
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


def machine_description() -> str:
    cores = usable_cores()
    try:
        import torch

        threads = f", torch {torch.get_num_threads()} threads"
    except ImportError:  # pragma: no cover
        threads = ""
    from colonslam.features.device import describe_device, resolve_device

    device = resolve_device("auto")
    gpu = describe_device(device) if device.type == "cuda" else "no GPU"
    return f"{platform.machine()} CPU, {cores} cores{threads}, {gpu}"


def format_value(value: float | None, digits: int = 2) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def pooled(evaluations: Iterable[Evaluation]) -> Evaluation:
    """Every sequence's outcomes in one evaluation: its P, R and F0.5 are those of TP, FP and FN summed
    over the sequences (what one long sequence would score), not means of per-sequence figures."""
    return Evaluation({(i, s): o for i, e in enumerate(evaluations) for s, o in e.outcome.items()})


def figures_text(*values: float) -> str:
    """``0.90 / 0.70 / 0.86``: figures side by side, '–' for an undefined one."""
    return " / ".join(format_value(v) for v in values)


def spread_text(values: Iterable[float]) -> str:
    """Mean ± standard deviation (min–max) of the defined values; '–' when none is."""
    v = [x for x in values if not math.isnan(x)]
    if not v:
        return "–"
    return f"{np.mean(v):.2f} ± {np.std(v):.2f} ({min(v):.2f}–{max(v):.2f})"


def markdown_table(header: Seq[str], rows: Iterable[Seq[str]], right_align: bool = False) -> list[str]:
    """A Markdown table's lines; ``right_align`` right-aligns every column but the first (figures)."""
    rule = ["---"] + ["---:" if right_align else "---"] * (len(header) - 1)
    return ["| " + " | ".join(header) + " |", "|" + "|".join(rule) + "|",
            *("| " + " | ".join(row) + " |" for row in rows)]


def format_runtime(seconds: float) -> str:
    if math.isnan(seconds):
        return "–"
    return f"{seconds:.1f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def select_variants(keys: str | None) -> tuple[Variant, ...]:
    """The Table 1 rows named by ``--rows`` (comma-separated keys), in the table's order."""
    if not keys:
        return TABLE1
    by_key = {v.key: v for v in TABLE1}
    wanted = [k.strip() for k in keys.split(",") if k.strip()]
    unknown = [k for k in wanted if k not in by_key]
    if unknown or not wanted:
        raise ConfigError("--rows", f"unknown row(s) {', '.join(unknown) or repr(keys)} (rows: {', '.join(by_key)})")
    return tuple(v for v in TABLE1 if v.key in wanted)


def parent_mode(variant: Variant) -> str:
    """The method whose row an indented "+ prior" label continues (the full method extends L's rows)."""
    return "network" if variant.mode == "full" else variant.mode


def shown_label(variant: Variant, above: Variant | None) -> str:
    """The label as printed under ``above``: an indented "+ prior" row whose own method's row is not
    above it (``--rows`` left that out) names the method, or it would read as the row above's."""
    if not variant.label.startswith("  +") or (above is not None and above.mode == parent_mode(variant)):
        return variant.label
    parent = next(v for v in TABLE1 if v.mode == parent_mode(variant) and not v.prior)
    return f"{parent.label} {variant.label.strip()}"


def table_rows(result: AblationResult) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the printed table: P/R per sequence, mean P/R/F0.5, mean runtime."""
    header = ["Method"]
    for name in result.sequences:
        header += [f"{name} P", f"{name} R"]
    header += ["Mean P", "Mean R", "Mean F0.5", "Runtime / seq"]
    body = []
    for i, variant in enumerate(result.variants):
        line = [shown_label(variant, result.variants[i - 1] if i else None)]
        for name in result.sequences:
            row = result.cell(variant, name)
            line += [format_value(row.evaluation.precision), format_value(row.evaluation.recall)] if row else ["", ""]
        p, r, f, t = result.mean(variant)
        line += [format_value(p), format_value(r), format_value(f), format_runtime(t)]
        body.append(line)
    return header, body


def to_markdown(result: AblationResult, machine: str = "") -> str:
    header, body = table_rows(result)
    lines = markdown_table(header, ([cell.replace("  + ", "+ ") for cell in line] for line in body), right_align=True)
    warm = ", ".join(f"{k}: {format_runtime(v)}" for k, v in result.warmup_s.items())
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
                         "FP": ev.fp, "TN": ev.tn, "FN": ev.fn, "precision": format_value(ev.precision, 4),
                         "recall": format_value(ev.recall, 4), "f05": format_value(ev.f05, 4),
                         "runtime_s": f"{row.runtime_s:.3f}",
                         "median_ms": f"{row.median_ms:.1f}", "p95_ms": f"{row.p95_ms:.1f}"})
    for variant in result.variants:
        p, r, f, t = result.mean(variant)
        writer.writerow({"method": variant.key, "mode": variant.mode, "prior": variant.prior,
                         "sequence": "mean", "precision": format_value(p, 4), "recall": format_value(r, 4),
                         "f05": format_value(f, 4),
                         "runtime_s": f"{t:.3f}"})
    return buffer.getvalue()
