"""``colonslam run`` and ``colonslam localize``: thin wrappers over ColonSLAM and map reuse."""

from __future__ import annotations

import dataclasses
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from colonslam.config import apply_overrides, load_toml, parse_assignment
from colonslam.errors import ConfigError, MapError
from colonslam.io.sequence import read_sequence
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import export_graphml, load_map, save_map
from colonslam.topo.models import Models
from colonslam.topo.reuse import localize, save_localization
from colonslam.topo.slam import ColonSLAM


@dataclass
class RunConfig:
    """The TOML layout: a ``[slam]`` table; ``--set slam.m=3`` (or just ``--set m=3``)."""

    slam: SLAMConfig = field(default_factory=SLAMConfig)


def _wrap(assignment: dict) -> dict:
    names = {f.name for f in dataclasses.fields(RunConfig)}
    return {k: v for k, v in assignment.items() if k in names} | (
        {"slam": {k: v for k, v in assignment.items() if k not in names}}
        if any(k not in names for k in assignment) else {})


def build_config(config_file: str | None = None, sets: list[str] | None = None, mode: str | None = None,
                 no_prior: bool = False, base: SLAMConfig | None = None) -> SLAMConfig:
    """Defaults (or ``base``) < TOML file < --set < --mode / --no-prior."""
    config = RunConfig(slam=base or SLAMConfig())
    if config_file:
        config = apply_overrides(config, _wrap(load_toml(config_file)), source=config_file)
    for text in sets or []:
        config = apply_overrides(config, _wrap(parse_assignment(text)), source=f"--set {text}")
    slam = config.slam
    if mode is not None:
        slam = apply_overrides(slam, {"mode": mode}, source="--mode")
    if no_prior:
        slam = dataclasses.replace(slam, prior=False)
    return slam


def config_from_map(recorded: dict) -> SLAMConfig:
    """The SLAMConfig a map was built with (extra recorded keys such as th_sim_used are dropped)."""
    names = {f.name for f in dataclasses.fields(SLAMConfig)}
    try:
        return apply_overrides(SLAMConfig(), {k: v for k, v in recorded.items() if k in names}, source="map.json")
    except ConfigError:
        return SLAMConfig()


def progress_bar():
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[status]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=Console(stderr=True), transient=False)


def _check_out(path: Path) -> None:
    if path.exists() and not path.is_dir():
        raise MapError(path, "output exists and is not a folder")


def run_command(args) -> int:
    out = Path(args.out)
    _check_out(out)
    sequence = read_sequence(args.sequence)
    config = build_config(args.config, args.set, args.mode, args.no_prior)
    scorer, matcher = Models(config).for_config(config)
    slam = ColonSLAM(config, scorer, matcher)
    start = time.perf_counter()
    with progress_bar() as progress:
        task = progress.add_task(f"{config.label()} {sequence.name}", total=len(sequence), status="")
        for submap in sequence.submaps:
            d = slam.process(submap)
            progress.update(task, advance=1, status=f"{len(slam.map.nodes)} nodes · submap {d.submap} → "
                                                    f"node {d.node} ({d.trigger}, {d.elapsed_ms:.0f} ms)")
    tmap = slam.map
    tmap.sequence_root = sequence.root
    save_map(tmap, out)
    export_graphml(tmap, out / "map.graphml")
    triggers = Counter(d.trigger for d in tmap.decisions)
    print(f"{sequence.name}: {len(sequence)} submaps -> {len(tmap.nodes)} nodes, {len(tmap.edges)} edges in "
          f"{time.perf_counter() - start:.1f} s ({config.label()}; localized by LightGlue "
          f"{triggers['lightglue']}, by the network {triggers['network']})")
    if sequence.labels is not None:
        from colonslam.evaluation.metrics import evaluate_nodes

        s = evaluate_nodes(tmap.nodes, sequence.labels).summary()
        print(f"against labels.txt: P {s['precision']:.3f}  R {s['recall']:.3f}  F0.5 {s['f05']:.3f}  "
              f"(TP {s['TP']}, FP {s['FP']}, TN {s['TN']}, FN {s['FN']})")
    print(f"map written to {out}")
    return 0


def localize_command(args) -> int:
    out = Path(args.out)
    _check_out(out)
    tmap = load_map(args.map)
    if tmap.sequence_root is None:
        raise MapError(args.map, "the map does not name its sequence; map reuse needs the map's keyframes")
    map_sequence = read_sequence(tmap.sequence_root)
    query = read_sequence(args.sequence)
    config = build_config(args.config, args.set, base=config_from_map(tmap.config))
    start_node = getattr(args, "start_node", None)
    scorer, matcher = Models(config).for_config(config)
    with progress_bar() as progress:
        task = progress.add_task(f"localize {query.name}", total=len(query), status="")
        result = localize(tmap, map_sequence, query, scorer, matcher, config, start_node=start_node,
                          on_decision=lambda d: progress.update(
                              task, advance=1, status=f"submap {d.submap} → "
                                                      f"{'lost' if d.node is None else f'node {d.node}'}"))
    save_localization(result, out, args.map, query.root)
    print(f"{query.name}: {result.localized}/{len(query)} submaps localized in {Path(args.map)} "
          f"({len(tmap.nodes)} nodes), {result.lost_events} time(s) lost, {len(result.edges_added)} new edges")
    print(f"decisions written to {out / 'localization.json'}", file=sys.stdout)
    return 0
