"""A saved map's nodes registered and written to ``MAP/registration.json``, reusing what has not changed.

``colonslam run`` calls this right after the map is saved, with the loop's own matcher (its
feature cache already holds the images the loop matched); ``colonslam register`` calls it on a map
saved earlier, with the matcher the map was built with.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from colonslam.errors import ColonSLAMError, MapError, warn
from colonslam.io.model import Sequence
from colonslam.io.paths import check_regular_file
from colonslam.register.node import MapRegistration, register_nodes
from colonslam.register.pair import FeatureMatcher, RegisterConfig
from colonslam.register.store import RegistrationFile, read_registration_file, registration_path, write_registration


def registration_settings(config: RegisterConfig, matcher: dict, sequence: Sequence) -> dict:
    """Everything a node's placements depend on besides its members: a change means recompute."""
    keep = ("matcher", "max_keypoints", "max_image_side", "adaptive")
    return {"register": config.to_dict(), **{k: matcher.get(k) for k in keep},
            "sequence": str(Path(sequence.root).resolve()), "submaps": len(sequence)}


def previous_registration(map_dir: str | Path) -> RegistrationFile | None:
    """What the map folder holds now, to reuse; a damaged file is reported and recomputed, never trusted.
    A FIFO, a socket or a device in its place is no damaged file but someone else's: refused, not replaced."""
    check_regular_file(registration_path(map_dir), MapError, "registration file")
    try:
        return read_registration_file(map_dir)
    except ColonSLAMError as error:
        warn(None, f"{error}; every node is registered again")
        return None


def register_map(map_dir: str | Path, nodes: list[list[int]], sequence: Sequence,
                 matcher: FeatureMatcher | Callable[[], FeatureMatcher], matcher_settings: dict,
                 config: RegisterConfig | None = None, previous: RegistrationFile | None = None,
                 recompute: bool = False) -> MapRegistration:
    """Register every node of the map in ``map_dir`` and write its ``registration.json`` (atomically).

    ``previous`` defaults to the file already in ``map_dir``; nodes whose members and settings are
    unchanged are copied from it. ``recompute`` ignores it.
    """
    config = config or RegisterConfig()
    if recompute:
        previous = None
    elif previous is None:
        previous = previous_registration(map_dir)
    settings = registration_settings(config, matcher_settings, sequence)
    result = register_nodes(nodes, sequence, matcher, config, previous, settings)
    write_registration(map_dir, result.registrations, settings)
    return result


def summary(result: MapRegistration, map_dir: str | Path) -> str:
    """One line: how many submaps of multi-submap nodes were placed, what was reused, the time."""
    multi = [r for r in result.registrations.values() if len(r.members) > 1]
    members = sum(len(r.members) - 1 for r in multi)
    placed = sum(len(r.registered) - 1 for r in multi)
    reused = f", {result.reused} reused" if result.reused else ""
    return (f"registration: {placed} of {members} submaps placed in their node's frame over {len(multi)} "
            f"multi-submap nodes ({result.computed} nodes computed{reused}, {result.seconds:.1f} s) -> "
            f"{registration_path(map_dir)}")
