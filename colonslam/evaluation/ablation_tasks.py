"""The ablation on an executor: every row of one sequence per task, the same rows in the same order.

An ablation row depends only on its sequence, so the table is the same whichever executor runs it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from colonslam.evaluation.ablation import run_ablation, variant_config
from colonslam.evaluation.tables import AblationResult
from colonslam.executor import Resources, map_ordered
from colonslam.topo.models import process_models


@dataclass(frozen=True)
class AblationJob:
    sequence: object  # io.model.Sequence
    base: object  # SLAMConfig
    variants: tuple
    saved: dict  # variant key -> TopologicalMap already in the output folder, reused
    models: object | None = None  # None: the worker's own models, loaded once per process


def _saved_lookup(saved: dict):
    return lambda variant, sequence, config: saved.get(variant.key)


def ablation_rows(job: AblationJob):
    """One sequence's rows (``run_ablation`` on it alone) and the maps of the rows it ran."""
    models = job.models if job.models is not None else process_models(job.base)
    maps: dict[str, object] = {}
    result = run_ablation([job.sequence], job.base, models, variants=job.variants, reuse=_saved_lookup(job.saved),
                          on_map=lambda variant, sequence, tmap: maps.__setitem__(variant.key, tmap),
                          warmup_known=None)
    return result, maps


def ablation_over(executor, sequences: Sequence, base, variants: Sequence, models=None,
                  reuse: Callable | None = None, on_row: Callable | None = None, on_map: Callable | None = None,
                  warmup_known: dict | None = None):
    """``run_ablation`` with each sequence's rows as one task: the same rows in the same order.

    ``reuse`` runs here (it reads this machine's saved maps); ``on_row`` and ``on_map`` are called
    here, in the sequential order, as each sequence finishes. A sequence whose every row is reused
    is scored here without a task. Row runtimes are measured inside the tasks, with as many
    sequences running at once as the executor allows."""
    variants = tuple(variants)
    jobs, reused_only = [], {}
    for sequence in sequences:
        saved = {}
        if reuse is not None:
            for variant in variants:
                tmap = reuse(variant, sequence, variant_config(base, variant))
                if tmap is not None:
                    saved[variant.key] = tmap
        if len(saved) == len(variants) and sequence.name in (warmup_known or {}):
            reused_only[sequence.name] = run_ablation([sequence], base, models, variants=variants,
                                                      reuse=_saved_lookup(saved), warmup_known=warmup_known)
        else:
            jobs.append(AblationJob(sequence, base, variants, saved, models))
    done = iter(map_ordered(executor, ablation_rows, jobs, Resources(cpus=1)))
    rows, warmup = [], {}
    for sequence in sequences:
        if sequence.name in reused_only:
            result, maps = reused_only[sequence.name], {}
        else:
            result, maps = next(done)
        for row in result.rows:
            if row.variant.key in maps and on_map is not None:
                on_map(row.variant, sequence, maps[row.variant.key])
            if on_row is not None:
                on_row(row)
        rows += result.rows
        warmup.update(result.warmup_s)
    return AblationResult(rows, [s.name for s in sequences], list(variants), warmup)
