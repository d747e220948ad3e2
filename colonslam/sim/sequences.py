"""Simulated sequences from a configuration: one sequence, or a profile's folder of sequences.

What ``colonslam simulate`` runs, and what tests, examples and benchmarks call: a profile with
one sequence (``tiny``, ``demo``) writes one sequence folder; a multi-sequence profile
(``paper``) writes ``<out>/seq_<i>`` with seed ``seed + i``, all in one atomic folder.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from colonslam.config import load_config
from colonslam.errors import ConfigError, SequenceError
from colonslam.io.atomic import atomic_directory
from colonslam.io.layout import is_sequence_folder
from colonslam.sim.config import SimulationConfig
from colonslam.sim.profiles import profile_config
from colonslam.sim.simulate import SimulationResult, World, _simulate_into, simulate_sequence
from colonslam.sim.variety import varied_config

Log = Callable[[str], None]


def simulation_config(profile: str, seed: int = 0, vary: bool = False, path: str | Path | None = None,
                      sets: list[str] | tuple[str, ...] = ()) -> SimulationConfig:
    """The profile, varied for ``seed`` when ``vary`` (``--vary``), then a TOML file and ``--set`` on top."""
    base = profile_config(profile)
    if vary:
        base = varied_config(base, seed)
    return submap_counts(base, load_config(base, path, sets or (), table="sim"))


def submap_counts(profile: SimulationConfig, config: SimulationConfig) -> SimulationConfig:
    """Honour ``trajectory.num_submaps`` for one-sequence profiles (``sequences`` is what is simulated)."""
    wanted = config.trajectory.num_submaps
    if wanted == profile.trajectory.num_submaps:
        return config
    if config.sequences != profile.sequences and config.sequences != [wanted]:
        raise ConfigError("--set", f"trajectory.num_submaps={wanted} disagrees with sequences={config.sequences}; "
                                   f"set one of them")
    if len(config.sequences) != 1:
        raise ConfigError("--set", f"the {config.profile} profile simulates {len(config.sequences)} sequences: set "
                                   f"sequences=[...] (submaps per sequence) instead of trajectory.num_submaps")
    return dataclasses.replace(config, sequences=[wanted])


def holds_sequences(path: Path) -> bool:
    """An earlier output of ``simulate`` (a sequence, or a folder of them) that may be replaced."""
    return is_sequence_folder(path) or any(is_sequence_folder(d) for d in path.iterdir() if d.is_dir())


def check_seed(seed: int) -> None:
    """Seeds feed numpy's SeedSequence, which takes only non-negative integers."""
    if seed < 0:
        raise ConfigError("--seed", f"must be a non-negative integer, got {seed}")


def with_submaps(config: SimulationConfig, submaps: int) -> SimulationConfig:
    return dataclasses.replace(config, trajectory=dataclasses.replace(config.trajectory, num_submaps=submaps))


def load_world(config: SimulationConfig, seed: int, mesh: list[str] | None, centerline: str | None) -> World | None:
    """The CT-derived colon of ``--mesh`` / ``--centerline``, or None for a procedural one."""
    if not mesh and not centerline:
        return None
    if not mesh or not centerline:
        raise ConfigError("--mesh" if not mesh else "--centerline", "--mesh and --centerline go together")
    from colonslam.sim.gca import load_ct_world

    return load_ct_world([Path(m) for m in mesh], Path(centerline), config, seed)


def simulate_profile(out: str | Path, profile: str = "tiny", seed: int = 0, overwrite: bool = False,
                     config: SimulationConfig | None = None) -> SimulationResult:
    """One-sequence profiles (tiny, demo) in one call."""
    config = config or profile_config(profile)
    return simulate_sequence(out, with_submaps(config, config.sequences[0]), seed, overwrite=overwrite)


def simulate_sequences(out: str | Path, config: SimulationConfig, seed: int = 0, mesh: list[str] | None = None,
                       centerline: str | None = None, overwrite: bool = False, log: Log | None = None,
                       on_result: Callable[[SimulationResult], None] | None = None,
                       config_of: Callable[[int], SimulationConfig] | None = None) -> list[SimulationResult]:
    """Every sequence of ``config``: ``out`` itself for one, ``out/seq_<i>`` (seed ``seed + i``) for several.

    ``config_of(seed)``: the configuration of each sequence's seed (``--vary``) instead of ``config``.
    """
    out = Path(out)
    if len(config.sequences) == 1:
        one = with_submaps(config, config.sequences[0])
        result = simulate_sequence(out, one, seed, load_world(one, seed, mesh, centerline), overwrite=overwrite,
                                   log=log)
        if on_result is not None:
            on_result(result)
        return [result]
    results = []
    try:
        with atomic_directory(out, overwrite=overwrite) as tmp:
            for i, submaps in enumerate(config.sequences):
                one = with_submaps(config if config_of is None else config_of(seed + i), submaps)
                world = load_world(one, seed + i, mesh, centerline)
                if log is not None:
                    log(f"sequence seq_{i}: {submaps} submaps, seed {seed + i}")
                folder = tmp / f"seq_{i}"
                folder.mkdir()
                result = _simulate_into(folder, one, seed + i, world, log or (lambda _: None),
                                        sequence_name=folder.name)
                result.root = out / folder.name
                results.append(result)
                if on_result is not None:
                    on_result(result)
    except FileExistsError:
        raise SequenceError(out, "output folder already exists (choose another or pass --overwrite)") from None
    return results
