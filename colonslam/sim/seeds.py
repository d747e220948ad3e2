"""``colonslam simulate --seeds``: one sequence per seed, as many at once as an executor runs.

A simulation is a pure function of its seed, so the sequences are the same whichever executor
runs them (the sequential one in this process, or Ray).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from colonslam.errors import ConfigError
from colonslam.executor import Resources, map_ordered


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
