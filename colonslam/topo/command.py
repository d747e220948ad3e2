"""``colonslam run`` and ``colonslam localize``: thin wrappers over ColonSLAM and map reuse."""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path

from colonslam.errors import ColonSLAMError, MapError, OutputError, warn
from colonslam.io.layout import submap_clash
from colonslam.io.paths import check_new_output, check_output_folder
from colonslam.io.sequence import read_sequence
from colonslam.progress import progress_bar
from colonslam.register.maps import previous_registration, register_map, summary
from colonslam.topo.config import SLAMConfig, config_for_reuse
from colonslam.topo.map import Decision, is_map_folder, load_map, save_map
from colonslam.topo.models import Models
from colonslam.topo.reuse import localize, save_localization
from colonslam.topo.settings import Settings, resolve_settings
from colonslam.topo.slam import map_sequence


def check_cache_dir(config: Settings | SLAMConfig) -> None:
    if config.cache_dir:
        check_output_folder(config.cache_dir)


def run_command(args) -> int:
    out = Path(args.out)
    config = resolve_settings(args.config, args.set, mode=args.mode, no_prior=args.no_prior)
    sequence = read_sequence(args.sequence)
    check_new_output(out, overwrite=getattr(args, "overwrite", False), inputs=[args.sequence], is_ours=is_map_folder,
                     what="map")
    clash = submap_clash(sequence.root, out)
    if clash:
        raise OutputError(out, f"is inside the sequence {sequence.root}, where {clash}: the map would be read as a "
                               f"submap and the sequence would no longer load (write the map elsewhere)")
    check_cache_dir(config)
    models = Models(config)
    print(models.describe(config), file=sys.stderr)
    scorer, matcher = models.for_config(config)
    start = time.perf_counter()
    with progress_bar() as progress:
        task = progress.add_task(f"{config.label()} {sequence.name}", total=len(sequence))
        nodes = Counter()

        def show(d: Decision) -> None:
            nodes[d.node] += 1
            progress.update(task, advance=1, status=f"{len(nodes)} nodes · submap {d.submap} → node {d.node} "
                                                    f"({d.trigger}, {d.elapsed_ms:.0f} ms)")

        tmap = map_sequence(sequence, config, scorer, matcher, on_decision=show)
    register = not getattr(args, "no_register", False)
    previous = previous_registration(out) if register and is_map_folder(out) else None
    save_map(tmap, out)
    triggers = Counter(d.trigger for d in tmap.decisions)
    print(f"{sequence.name}: {len(sequence)} submaps -> {len(tmap.nodes)} nodes, {len(tmap.edges)} edges in "
          f"{time.perf_counter() - start:.1f} s ({config.label()}; localized by LightGlue "
          f"{triggers['lightglue']}, by the network {triggers['network']})")
    if sequence.labels is not None:
        from colonslam.evaluation.metrics import evaluate_nodes
        from colonslam.io.labels import own_labels_path

        s = evaluate_nodes(tmap.nodes, sequence.labels).summary()
        print(f"against {own_labels_path(sequence.root).name}: P {s['precision']:.3f}  R {s['recall']:.3f}  F0.5 {s['f05']:.3f}  "
              f"(TP {s['TP']}, FP {s['FP']}, TN {s['TN']}, FN {s['FN']})")
    if register:
        register_saved(out, tmap, sequence, models, previous)
    print(f"map written to {out}")
    return 0


def register_saved(out: Path, tmap, sequence, models: Models, previous) -> None:
    """Node registration after the map is saved: the map stands even when registration cannot run
    (no LightGlue weights installed); ``colonslam register`` can add it later."""
    try:
        result = register_map(out, tmap.nodes, sequence, models.matcher, models.settings.to_dict(), previous=previous)
    except ColonSLAMError as error:
        warn(None, f"node registration skipped: {error} (run 'colonslam register {out}' once it is fixed)")
        return
    print(summary(result, out))


def localize_command(args) -> int:
    out = Path(args.out)
    check_output_folder(out)
    tmap = load_map(args.map)
    if tmap.sequence_root is None:
        raise MapError(args.map, "the map does not name its sequence; map reuse needs the map's keyframes")
    mapped = read_sequence(tmap.sequence_root)
    query = read_sequence(args.sequence)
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
