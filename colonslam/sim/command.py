"""``colonslam simulate``: profile + overrides -> one sequence folder, or a folder of sequences."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from colonslam.config import load_config
from colonslam.errors import ConfigError, SequenceError
from colonslam.io.atomic import atomic_directory
from colonslam.io.layout import is_sequence_folder
from colonslam.io.paths import check_new_output, check_output_folder
from colonslam.sim.config import SimulationConfig
from colonslam.sim.profiles import profile_config
from colonslam.sim.simulate import (
    SimulationResult,
    World,
    _simulate_into,
    simulate_sequence,
)
from colonslam.sim.variety import varied_config


def simulate_profile(out: str | Path, profile: str = "tiny", seed: int = 0, overwrite: bool = False,
                     config: SimulationConfig | None = None) -> SimulationResult:
    """Library entry for one-sequence profiles (tiny, demo): what tests and examples call."""
    config = config or profile_config(profile)
    return simulate_sequence(out, with_submaps(config, config.sequences[0]), seed, overwrite=overwrite)


def with_submaps(config: SimulationConfig, submaps: int) -> SimulationConfig:
    return dataclasses.replace(config, trajectory=dataclasses.replace(config.trajectory, num_submaps=submaps))


def load_world(config: SimulationConfig, seed: int, mesh: list[str] | None, centerline: str | None) -> World | None:
    if not mesh and not centerline:
        return None
    if not mesh or not centerline:
        raise ConfigError("--mesh" if not mesh else "--centerline", "--mesh and --centerline go together")
    from colonslam.sim.gca import load_ct_world

    return load_ct_world([Path(m) for m in mesh], Path(centerline), config, seed)


def check_seed(seed: int) -> None:
    """Seeds feed numpy's SeedSequence, which takes only non-negative integers."""
    if seed < 0:
        raise ConfigError("--seed", f"must be a non-negative integer, got {seed}")


def configure(args, seed: int) -> SimulationConfig:
    """The profile, varied for ``seed`` with ``--vary``, then the TOML file and ``--set`` on top."""
    base = profile_config(args.profile)
    if getattr(args, "vary", False):
        base = varied_config(base, seed)
    return submap_counts(base, load_config(base, getattr(args, "config", None), getattr(args, "set", []) or [],
                                           table="sim"))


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


def _holds_sequences(path: Path) -> bool:
    return is_sequence_folder(path) or any(is_sequence_folder(d) for d in path.iterdir() if d.is_dir())


def simulate_command(args) -> int:
    check_seed(args.seed)
    config = configure(args, args.seed)
    log = (lambda msg: print(f"  {msg}", file=sys.stderr, flush=True)) if not getattr(args, "quiet", False) else None
    out = Path(args.out)
    if getattr(args, "seeds", None):
        check_output_folder(out)  # a folder of seed_<n> sequences, filled (and resumed) one by one
        return _simulate_seeds(args, config)
    check_new_output(out, overwrite=args.overwrite, inputs=[*(args.mesh or []), args.centerline],
                     is_ours=_holds_sequences, what="simulated sequence")
    if len(config.sequences) == 1:
        config = with_submaps(config, config.sequences[0])
        world = load_world(config, args.seed, args.mesh, args.centerline)
        result = simulate_sequence(out, config, args.seed, world, overwrite=args.overwrite, log=log)
        _report(result)
        return 0
    try:
        with atomic_directory(out, overwrite=args.overwrite) as tmp:
            for i, submaps in enumerate(config.sequences):
                seed = args.seed + i
                one = with_submaps(configure(args, seed), submaps)
                world = load_world(one, seed, args.mesh, args.centerline)
                print(f"sequence seq_{i}: {submaps} submaps, seed {seed}", file=sys.stderr, flush=True)
                folder = tmp / f"seq_{i}"
                folder.mkdir()
                result = _simulate_into(folder, one, seed, world, log or (lambda _: None), sequence_name=folder.name)
                result.root = out / folder.name
                _report(result)
    except FileExistsError:
        raise SequenceError(out, "output folder already exists (choose another or pass --overwrite)") from None
    return 0


def _simulate_seeds(args, config: SimulationConfig) -> int:
    """``--seeds A-B``: one sequence per seed through the batch executor (Ray when installed)."""
    from colonslam.batch.executor import executor_from_args
    from colonslam.batch.loops import parse_seeds, simulate_seeds

    seeds = parse_seeds(args.seeds)
    executor = executor_from_args(args, ray_by_default=True, log=lambda m: print(m, file=sys.stderr, flush=True))
    print(f"{len(seeds)} seeds into {args.out}/seed_<n>; {executor.describe()}", file=sys.stderr, flush=True)

    def done(job, result) -> None:
        if result is None:
            print(f"{job.out}: exists, kept (--overwrite to simulate it again)")
        else:
            _report(result)

    simulate_seeds(args.out, config, seeds, executor, args.mesh or (), args.centerline, args.overwrite, on_done=done,
                   config_of=(lambda seed: configure(args, seed)) if getattr(args, "vary", False) else None)
    return 0


def _report(result: SimulationResult) -> None:
    s = result.statistics
    print(f"{result.root}: {result.num_submaps} submaps, {result.num_keyframes} keyframes in {result.seconds:.1f} s "
          f"(rendering {result.render_seconds:.1f} s, {result.num_keyframes / max(result.render_seconds, 1e-9):.1f} "
          f"frames/s)")
    print(f"  labels: {s.format()}")


def relabel_command(args) -> int:
    from colonslam.sim.config import GroundTruthConfig
    from colonslam.sim.relabel import recorded_simulation, relabel_sequence

    ground_truth = load_config(GroundTruthConfig(), args.config, args.set, table="ground_truth")
    root = Path(args.sequence)
    world = None
    if args.mesh or args.centerline:
        config, seed, _ = recorded_simulation(root)
        world = load_world(config, seed, args.mesh, args.centerline)
    statistics = relabel_sequence(root, ground_truth, world)
    print(f"{root}: labels rewritten")
    print(f"  labels: {statistics.format()}")
    return 0
