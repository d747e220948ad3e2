"""``colonslam relabel``: a simulated sequence's labels and ground truth derived again, without rendering."""

from __future__ import annotations

from pathlib import Path

from colonslam.config import load_config


def relabel_command(args) -> int:
    from colonslam.sim.config import GroundTruthConfig
    from colonslam.sim.relabel import recorded_world, relabel_sequence

    ground_truth = load_config(GroundTruthConfig(), args.config, args.set, table="ground_truth")
    root = Path(args.sequence)
    statistics = relabel_sequence(root, ground_truth, recorded_world(root, args.mesh, args.centerline))
    print(f"{root}: labels rewritten")
    print(f"  labels: {statistics.format()}")
    return 0
