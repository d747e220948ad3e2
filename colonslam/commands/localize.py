"""``colonslam localize``: a second exploration localized in a saved map (map reuse, no new nodes)."""

from __future__ import annotations

import sys
from pathlib import Path

from colonslam.commands.common import check_cache_dir
from colonslam.errors import MapError
from colonslam.io.layout import check_outside_submaps
from colonslam.io.paths import check_output_folder
from colonslam.io.sequence import read_sequence
from colonslam.progress import progress_bar
from colonslam.topo.config import config_for_reuse
from colonslam.topo.map import load_map
from colonslam.topo.models import Models
from colonslam.topo.reuse import localize, save_localization
from colonslam.topo.settings import resolve_settings


def localize_command(args) -> int:
    out = Path(args.out)
    check_output_folder(out)
    tmap = load_map(args.map)
    if tmap.sequence_root is None:
        raise MapError(args.map, "the map does not name its sequence; map reuse needs the map's keyframes")
    mapped = read_sequence(tmap.sequence_root)
    query = read_sequence(args.sequence)
    check_outside_submaps(out, [mapped.root, query.root], "localization")
    config = resolve_settings(args.config, args.set, base=config_for_reuse(tmap.config))
    check_cache_dir(config)
    start_node = getattr(args, "start_node", None)
    scorer, matcher = Models(config).for_config(config)
    with progress_bar() as progress:
        task = progress.add_task(f"localize {query.name}", total=len(query))
        result = localize(tmap, mapped, query, scorer, matcher, config, start_node=start_node,
                          on_decision=lambda d: progress.update(
                              task, advance=1, status=f"submap {d.submap} → "
                                                      f"{'lost' if d.node is None else f'node {d.node}'}"))
    save_localization(result, out, args.map, query.root)
    print(f"{query.name}: {result.localized}/{len(query)} submaps localized in {Path(args.map)} "
          f"({len(tmap.nodes)} nodes), {result.lost_events} time(s) lost, {len(result.edges_added)} new edges")
    print(f"decisions written to {out / 'localization.json'}", file=sys.stdout)
    return 0
