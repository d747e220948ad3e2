"""The other heavy loops on the batch executor: simulator seeds, training activations, ablation rows.

Each splits its work into independent pieces that are exactly the pieces of the sequential loop
(one seed, one training sequence, one sequence's ablation rows), so the results are the same
whichever executor runs them: a simulation is a pure function of its seed, trunk activations are
computed per sequence in the same batches, and an ablation row depends only on its sequence.
"""

from __future__ import annotations

import contextlib
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from colonslam.batch.executor import Resources, map_ordered
from colonslam.batch.sequences import process_models
from colonslam.errors import ConfigError

# --- simulator seeds -------------------------------------------------------------------------


def parse_seeds(text: str) -> list[int]:
    """``1000-1049`` or ``1,5,7-9`` -> the seeds, in order, each once."""
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not match:
            raise ConfigError("--seeds", f"expected A-B or a comma list of seeds and ranges, got {text!r}")
        first, last = int(match.group(1)), int(match.group(2) or match.group(1))
        if last < first:
            raise ConfigError("--seeds", f"range {part!r} ends before it starts")
        seeds += [s for s in range(first, last + 1) if s not in seeds]
    return seeds


@dataclass(frozen=True)
class SeedJob:
    out: str  # the sequence folder this seed writes
    config: object  # SimulationConfig with the number of submaps set
    seed: int
    mesh: tuple[str, ...] = ()
    centerline: str | None = None
    overwrite: bool = False


def simulate_seed(job: SeedJob):
    """One seed's sequence (``simulate_sequence``, atomic); None when it exists and is kept."""
    from colonslam.sim.sequences import load_world
    from colonslam.sim.simulate import simulate_sequence

    if Path(job.out).exists() and not job.overwrite:
        return None
    world = load_world(job.config, job.seed, list(job.mesh) or None, job.centerline)
    return simulate_sequence(job.out, job.config, job.seed, world, overwrite=job.overwrite)


def simulate_seeds(out: str | Path, config, seeds: Sequence[int], executor, mesh: Sequence[str] = (),
                   centerline: str | None = None, overwrite: bool = False,
                   on_done: Callable[[SeedJob, object], None] | None = None,
                   config_of: Callable[[int], object] | None = None) -> list:
    """``<out>/seed_<n>`` per seed, as many at once as the executor runs; existing ones are kept
    (a rerun after an interrupt simulates only the missing seeds) unless ``overwrite``.
    ``config_of(seed)``: a configuration per seed (``simulate --vary``) instead of ``config``."""
    from colonslam.sim.sequences import with_submaps

    if len(config.sequences) != 1:
        raise ConfigError("--seeds", f"the profile has {len(config.sequences)} sequences per seed; --seeds makes "
                                     f"one per seed (use tiny or demo, or --set sequences=[N])")
    one = with_submaps(config, config.sequences[0])
    jobs = [SeedJob(str(Path(out) / f"seed_{seed}"),
                    one if config_of is None else with_submaps(config_of(seed), config.sequences[0]), seed,
                    tuple(mesh), centerline, overwrite) for seed in seeds]
    return map_ordered(executor, simulate_seed, jobs, Resources(cpus=1),
                       on_done=(lambda i, r: on_done(jobs[i], r)) if on_done is not None else None)


# --- training: the frozen trunk's activations ------------------------------------------------

_BACKBONES: dict[object, object] = {}  # per process: each worker builds the trunk once


@dataclass(frozen=True)
class TrunkJob:
    sequence: str
    backbone: object  # BackboneConfig
    cache_dir: str
    batch_size: int


def cache_trunk(job: TrunkJob) -> int:
    """Compute (or find) one sequence's trunk activations in the disk cache; returns the keyframes."""
    from colonslam.features.backbones import build_backbone
    from colonslam.features.cache import ArrayCache
    from colonslam.io.sequence import read_sequence
    from colonslam.training.data import trunk_features

    backbone = _BACKBONES.get(job.backbone)
    if backbone is None:
        backbone = _BACKBONES.setdefault(job.backbone, build_backbone(job.backbone))
    sequence = read_sequence(job.sequence)
    keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
    trunk_features(backbone, keyframes, ArrayCache("trunk", max_items=1, disk_dir=job.cache_dir), job.batch_size)
    return len(keyframes)


def cache_trunk_activations(paths: Sequence[str | Path], backbone_config, cache_dir: str | Path, batch_size: int,
                            executor, on_done: Callable[[int, int], None] | None = None) -> int:
    """Fill ``cache_dir`` with every sequence's activations, one task per sequence; training then
    reads them from disk. Returns the number of keyframes."""
    jobs = [TrunkJob(str(p), backbone_config, str(cache_dir), batch_size) for p in paths]
    return sum(map_ordered(executor, cache_trunk, jobs, Resources(cpus=1), on_done=on_done))


@contextlib.contextmanager
def prefilled_trunk_cache(paths: Sequence[str | Path], config, cache_dir: str | Path | None, executor,
                          scratch_parent: str | Path = ".", log: Callable[[str], None] | None = None
                          ) -> Iterator[str | None]:
    """The cache folder training should read, filled by the executor first when it is parallel.

    Sequentially there is nothing to prefill (training computes each activation once anyway).
    In parallel without ``--cache-dir`` the activations go to a scratch folder beside the output,
    removed afterwards; on a cluster, pass a ``--cache-dir`` every node can write."""
    if executor.name == "sequential":
        yield None if cache_dir is None else str(cache_dir)
        return
    scratch = None
    if cache_dir is None:
        Path(scratch_parent).mkdir(parents=True, exist_ok=True)
        scratch = cache_dir = tempfile.mkdtemp(prefix=".colonslam-trunk-", dir=scratch_parent)
    try:
        if log is not None:
            log(f"trunk activations of {len(paths)} sequences into {cache_dir}; {executor.describe()}")
        cache_trunk_activations(paths, config.backbone, cache_dir, config.trunk_batch, executor)
        yield str(cache_dir)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


# --- the ablation: every row of one sequence per task ----------------------------------------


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
    from colonslam.evaluation.ablation import run_ablation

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
    from colonslam.evaluation.ablation import AblationResult, run_ablation, variant_config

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
