"""Named simulation profiles: ``tiny`` (tests), ``demo`` (the README demo), ``paper`` (benchmarks).

| profile | sequences (submaps)        | keyframes/submap | image   | colon explored         |
|---------|----------------------------|------------------|---------|------------------------|
| tiny    | 1 (10)                     | 8-10             | 256x208 | rectum to ~0.45 m      |
| demo    | 1 (35)                     | 12-18            | 320x256 | whole colon, to cecum  |
| paper   | 5 (97, 120, 168, 72, 172)  | 12-18            | 320x256 | whole colon, to cecum  |

The paper profile's sizes are those of the paper's evaluation sequences; sequence ``i`` of a
multi-sequence profile uses seed ``seed + i`` and is written to ``<out>/seq_<i>``.
"""

from __future__ import annotations

import dataclasses

from colonslam.errors import ConfigError
from colonslam.sim.config import SimulationConfig

PROFILES = ("tiny", "demo", "paper")
PAPER_SUBMAPS = [97, 120, 168, 72, 172]


def profile_config(name: str) -> SimulationConfig:
    config = SimulationConfig(profile=name)
    if name == "demo":
        return config
    if name == "tiny":
        config.render = dataclasses.replace(config.render, width=256, height=208)
        config.trajectory = dataclasses.replace(config.trajectory, num_submaps=10, explore_to_mm=450.0,
                                                insertion_fraction=0.3, submap_seconds=(3.0, 4.5),
                                                local_revisit_probability=0.5, long_term_revisit_mm=(120.0, 200.0))
        config.slam = dataclasses.replace(config.slam, keyframes_per_submap=(8, 10), points_per_submap=500)
        config.appearance = dataclasses.replace(config.appearance, num_fluid_patches=6)
        config.sequences = [10]
        return config
    if name == "paper":
        config.trajectory = dataclasses.replace(config.trajectory, long_term_revisits=2)
        config.sequences = list(PAPER_SUBMAPS)
        return config
    raise ConfigError("--profile", f"unknown profile {name!r} (use one of {', '.join(PROFILES)})")
