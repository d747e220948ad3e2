"""``colonslam simulate``: profile + overrides -> one sequence folder, or a folder of sequences.

The work is ``colonslam.sim.sequences`` (and ``colonslam.sim.seeds.simulate_seeds`` for
``--seeds``); this module reads the options and prints what was written.
"""

from __future__ import annotations

import sys
from pathlib import Path

from colonslam.commands.common import executor_from_args
from colonslam.io.paths import check_new_output, check_output_folder
from colonslam.sim.sequences import check_seed, holds_sequences, simulate_sequences, simulation_config
from colonslam.sim.simulate import SimulationResult


def simulate_command(args) -> int:
    check_seed(args.seed)
    def config_of(seed: int):
        return simulation_config(args.profile, seed, getattr(args, "vary", False), getattr(args, "config", None),
                                 getattr(args, "set", []) or [])

    config = config_of(args.seed)
    varied = config_of if getattr(args, "vary", False) else None
    if getattr(args, "seeds", None):
        check_output_folder(args.out)  # a folder of seed_<n> sequences, filled (and resumed) one by one
        return _simulate_seeds(args, config, varied)
    check_new_output(Path(args.out), overwrite=args.overwrite, inputs=[*(args.mesh or []), args.centerline],
                     is_ours=holds_sequences, what="simulated sequence")
    log = (lambda msg: print(f"  {msg}", file=sys.stderr, flush=True)) if not getattr(args, "quiet", False) else None
    simulate_sequences(args.out, config, args.seed, args.mesh, args.centerline, args.overwrite, log,
                       on_result=_report, config_of=varied)
    return 0


def _simulate_seeds(args, config, config_of) -> int:
    """``--seeds A-B``: one sequence per seed through the executor (Ray when installed)."""
    from colonslam.sim.seeds import parse_seeds, simulate_seeds

    seeds = parse_seeds(args.seeds)
    executor = executor_from_args(args, ray_by_default=True, log=lambda m: print(m, file=sys.stderr, flush=True))
    print(f"{len(seeds)} seeds into {args.out}/seed_<n>; {executor.describe()}", file=sys.stderr, flush=True)

    def done(job, result) -> None:
        if result is None:
            print(f"{job.out}: exists, kept (--overwrite to simulate it again)")
        else:
            _report(result)

    simulate_seeds(args.out, config, seeds, executor, args.mesh or (), args.centerline, args.overwrite, on_done=done,
                   config_of=config_of)
    return 0


def _report(result: SimulationResult) -> None:
    s = result.statistics
    print(f"{result.root}: {result.num_submaps} submaps, {result.num_keyframes} keyframes in {result.seconds:.1f} s "
          f"(rendering {result.render_seconds:.1f} s, {result.num_keyframes / max(result.render_seconds, 1e-9):.1f} "
          f"frames/s)")
    print(f"  labels: {s.format()}")
