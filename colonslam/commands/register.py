"""``colonslam register``: place each node's submaps of a saved map in one frame (registration.json)."""

from __future__ import annotations

from pathlib import Path

from colonslam.errors import MapError
from colonslam.io.sequence import read_sequence
from colonslam.register.maps import register_map, summary
from colonslam.topo.config import config_for_reuse
from colonslam.topo.map import load_map
from colonslam.topo.models import Models
from colonslam.topo.settings import resolve_settings


def register_command(args) -> int:
    tmap = load_map(args.map)
    map_dir = Path(args.map)
    map_dir = map_dir if map_dir.is_dir() or not map_dir.suffix else map_dir.parent
    root = args.sequence or tmap.sequence_root
    if root is None:
        raise MapError(args.map, "the map does not name its sequence; pass --sequence SEQ")
    sequence = read_sequence(root)
    if len(sequence) < tmap.num_submaps:
        raise MapError(args.map, f"holds {tmap.num_submaps} submaps, but the sequence {sequence.root} has only "
                                 f"{len(sequence)}: not this map's sequence")
    config = resolve_settings(None, getattr(args, "set", None) or (), base=config_for_reuse(tmap.config))
    models = Models(config)
    result = register_map(map_dir, tmap.nodes, sequence, models.matcher, models.settings.to_dict(),
                          recompute=getattr(args, "recompute", False))
    print(summary(result, map_dir))
    return 0
