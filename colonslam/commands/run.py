"""``colonslam run``: a sequence -> its map (scored when labelled), then each node registered."""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path

from colonslam.commands.common import check_cache_dir
from colonslam.errors import ColonSLAMError, warn
from colonslam.evaluation.maps import map_and_score
from colonslam.io.labels import own_labels_path
from colonslam.io.layout import check_outside_submaps
from colonslam.io.paths import check_new_output
from colonslam.io.sequence import read_sequence
from colonslam.progress import progress_bar
from colonslam.register.maps import previous_registration, register_map, summary
from colonslam.topo.map import Decision, is_map_folder, save_map
from colonslam.topo.models import Models
from colonslam.topo.settings import resolve_settings


def run_command(args) -> int:
    out = Path(args.out)
    config = resolve_settings(args.config, args.set, mode=args.mode, no_prior=args.no_prior)
    sequence = read_sequence(args.sequence)
    check_new_output(out, overwrite=getattr(args, "overwrite", False), inputs=[args.sequence], is_ours=is_map_folder,
                     what="map")
    check_outside_submaps(out, [sequence.root], "map")
    check_cache_dir(config)
    register = not getattr(args, "no_register", False)
    previous = previous_registration(out) if register and is_map_folder(out) else None  # (refused before the work)
    models = Models(config)
    scorer, matcher = models.for_config(config)  # a bad checkpoint is refused before anything is printed
    print(models.describe(config), file=sys.stderr)
    start = time.perf_counter()
    with progress_bar() as progress:
        task = progress.add_task(f"{config.label()} {sequence.name}", total=len(sequence))
        nodes = Counter()

        def show(d: Decision) -> None:
            nodes[d.node] += 1
            progress.update(task, advance=1, status=f"{len(nodes)} nodes · submap {d.submap} → node {d.node} "
                                                    f"({d.trigger}, {d.elapsed_ms:.0f} ms)")

        mapped = map_and_score(sequence, config, scorer, matcher, on_decision=show)
    tmap = mapped.tmap
    save_map(tmap, out)
    triggers = Counter(d.trigger for d in tmap.decisions)
    print(f"{sequence.name}: {len(sequence)} submaps -> {len(tmap.nodes)} nodes, {len(tmap.edges)} edges in "
          f"{time.perf_counter() - start:.1f} s ({config.label()}; localized by LightGlue "
          f"{triggers['lightglue']}, by the network {triggers['network']})")
    if mapped.evaluation is not None:
        s = mapped.evaluation.summary()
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
