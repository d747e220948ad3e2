"""``colonslam evaluate``: score maps against labels, run the ablation table, sweep th_sim."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import platform
from pathlib import Path

from colonslam.config import apply_overrides, load_config
from colonslam.errors import ConfigError, MapError, warn
from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.io.atomic import atomic_write_text
from colonslam.io.labels import labels_for_map
from colonslam.io.model import CovisibilityLabels
from colonslam.io.paths import check_output_folder
from colonslam.io.sequence import read_sequence
from colonslam.topo.config import SLAMConfig, config_from_map
from colonslam.topo.map import TopologicalMap, load_map, save_map


def machine_description() -> str:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    try:
        import torch

        threads = f", torch {torch.get_num_threads()} threads"
    except ImportError:  # pragma: no cover
        threads = ""
    return f"{platform.machine()} CPU, {cores} cores{threads}, no GPU"


def _fmt(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.3f}"


def map_labels(tmap: TopologicalMap, map_dir: str | Path, labels_path: str | None) -> CovisibilityLabels:
    map_file = Path(map_dir) / "map.json" if Path(map_dir).is_dir() else Path(map_dir)
    used = [s for members in tmap.nodes for s in members]
    return labels_for_map(map_file, tmap.sequence_root, used, labels_path)


def evaluation_report(tmap: TopologicalMap, evaluation: Evaluation) -> dict:
    return {"summary": evaluation.summary(), "outcome": {str(k): v for k, v in sorted(evaluation.outcome.items())},
            "false_localizations": {str(n): {"false": s, "members": tmap.nodes[n]}
                                    for n, s in evaluation.false_localizations(tmap.nodes).items()}}


def _print_table(title: str, header: list[str], rows: list[list[str]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for i, name in enumerate(header):
        table.add_column(name, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    Console().print(table)


def evaluate_maps(args) -> int:
    from colonslam.evaluation.figures import plot_chain_and_graph

    out = Path(args.out) if args.out else None
    if out is not None:
        check_output_folder(out)
    rows, reports, notes = [], {}, []
    for map_dir in args.maps:
        tmap = load_map(map_dir)
        evaluation = evaluate_nodes(tmap.nodes, map_labels(tmap, map_dir, args.labels))
        s = evaluation.summary()
        name = Path(map_dir).resolve().name
        rows.append([name, str(tmap.num_submaps), str(len(tmap.nodes)), str(s["TP"]), str(s["FP"]), str(s["TN"]),
                     str(s["FN"]), _fmt(s["precision"]), _fmt(s["recall"]), _fmt(s["f05"])])
        reports[name] = evaluation_report(tmap, evaluation)
        false = evaluation.false_localizations(tmap.nodes)
        notes.append(f"{name}: false localizations per node" if false else f"{name}: no false localizations")
        notes += [f"  node {n}: submap(s) {', '.join(map(str, wrong))} wrongly merged (node holds {tmap.nodes[n]})"
                  for n, wrong in false.items()]
        if out is not None:
            suffix = f"_{name}" if len(args.maps) > 1 else ""
            plot_chain_and_graph(tmap, out / f"fig3{suffix}.png", evaluation, title=name)
    _print_table("Precision / recall (the paper's protocol)",
                 ["Map", "Submaps", "Nodes", "TP", "FP", "TN", "FN", "P", "R", "F0.5"], rows)
    print("\n".join(notes))
    if out is not None:
        atomic_write_text(out / "evaluation.json", json.dumps(reports, indent=1) + "\n")
        print(f"written to {out}")
    return 0


SLAM_FIELDS = [f.name for f in dataclasses.fields(SLAMConfig)]
# Parameters a row without a place scorer / without LightGlue does not depend on.
SCORER_FIELDS = {"th_sim", "top_k", "checkpoint", "covisibility_filter", "covisibility_threshold",
                 "vote_threshold", "vote_candidates", "vote_lightglue"}
MATCHER_FIELDS = {"th_lg", "lg_images", "lg_max_nodes", "lg_max_pairs", "matcher", "max_keypoints"}


def relevant(config: SLAMConfig) -> dict:
    """The parameters a row's result depends on (caches and map-reuse settings never matter)."""
    ignore = {"cache_dir", "lost_after"}
    ignore |= set() if config.scorer_mode else SCORER_FIELDS
    ignore |= set() if config.uses_lightglue else MATCHER_FIELDS
    return {k: v for k, v in dataclasses.asdict(config).items() if k not in ignore}


def _read_warmup(path: Path) -> dict:
    """Warm-up times of earlier runs into the same --out; a damaged file only loses them."""
    try:
        known = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        known = None
    if not isinstance(known, dict) or not all(isinstance(v, (int, float)) for v in known.values()):
        warn(path, "unreadable; the warm-up times it held are measured again")
        return {}
    return known


def ablation(args) -> int:
    from rich.console import Console

    from colonslam.evaluation.ablation import (
        run_ablation,
        table_rows,
        to_csv,
        to_markdown,
    )
    from colonslam.evaluation.figures import plot_chain_and_graph
    from colonslam.topo.models import Models

    if not args.out:
        raise ConfigError("--out", "the ablation needs --out DIR for its CSV and Markdown tables")
    out = Path(args.out)
    check_output_folder(out)
    sequences = [read_sequence(path) for path in args.ablation]
    names = [s.name for s in sequences]
    if len(set(names)) != len(names):  # two sequences with one name would share a column
        for i, s in enumerate(sequences):
            s.name = f"{s.name}#{i}"
    base = load_config(SLAMConfig(), args.config, args.set, table="slam")
    console = Console(stderr=True)

    def on_row(row):
        s = row.evaluation.summary()
        console.print(f"{row.sequence:>12}  {row.variant.key:<16} P {_fmt(s['precision'])}  R {_fmt(s['recall'])}"
                      f"  {row.nodes:>3} nodes  {row.runtime_s:7.1f} s")

    def on_map(variant, sequence, tmap):
        save_map(tmap, out / "maps" / sequence.name / variant.key)
        if variant.mode == "full":
            plot_chain_and_graph(tmap, out / f"fig3_{sequence.name}.png",
                                 evaluate_nodes(tmap.nodes, sequence.labels), title=f"{sequence.name} · full")

    warmup_file = out / "warmup.json"
    known = _read_warmup(warmup_file)

    def reuse(variant, sequence, config):
        """A row already computed into --out with this exact configuration is scored, not re-run."""
        folder = out / "maps" / sequence.name / variant.key
        if not (folder / "map.json").exists():
            return None
        try:
            tmap = load_map(folder)
        except MapError:
            return None
        same = (tmap.sequence_root == Path(sequence.root).resolve() and tmap.num_submaps == len(sequence)
                and set(SLAM_FIELDS) <= set(tmap.config)
                and relevant(config_from_map(tmap.config)) == relevant(config))
        if same:
            console.print(f"{sequence.name:>12}  {variant.key:<16} reused from {folder}")
        return tmap if same else None

    from colonslam.batch.executor import executor_from_args

    executor = executor_from_args(args, ray_by_default=False, log=console.print)
    if executor.name == "sequential":
        result = run_ablation(sequences, base, Models(base), on_row=on_row, on_map=on_map, reuse=reuse,
                              warmup_known=known)
    else:  # each sequence's rows as one task (row runtimes then share the machine)
        from colonslam.batch.loops import ablation_over
        from colonslam.evaluation.ablation import TABLE1

        result = ablation_over(executor, sequences, base, TABLE1, reuse=reuse, on_row=on_row, on_map=on_map,
                               warmup_known=known)
    atomic_write_text(warmup_file, json.dumps(known | result.warmup_s, indent=1) + "\n")
    machine = machine_description()
    atomic_write_text(out / "ablation.csv", to_csv(result))
    atomic_write_text(out / "ablation.md", to_markdown(result, machine))
    header, body = table_rows(result)
    _print_table(f"Ablation (paper's Table 1) · {machine}", header, body)
    print(f"tables written to {out / 'ablation.csv'} and {out / 'ablation.md'}")
    return 0


def sweep(args) -> int:
    from colonslam.evaluation.figures import plot_pr_curves
    from colonslam.evaluation.sweep import pooled, sweep_sequence
    from colonslam.topo.models import Models

    if not args.out:
        raise ConfigError("--out", "the sweep needs --out DIR for its PNG and CSV")
    out = Path(args.out)
    check_output_folder(out)
    modes = [m.strip() for m in args.sweep_modes.split(",") if m.strip()]
    base = load_config(SLAMConfig(), args.config, args.set, table="slam")
    models = Models(base)
    sequences = [read_sequence(path) for path in args.sweep]
    curves, marks, table = {}, {}, []
    for mode in modes:
        config = apply_overrides(base, {"mode": mode}, source="--sweep-modes")
        scorer, matcher = models.for_config(config)
        per_sequence = {}
        for sequence in sequences:
            points = sweep_sequence(sequence, dataclasses.replace(config, th_sim=None), scorer, matcher)
            per_sequence[sequence.name] = points
            table += [[config.label(), sequence.name, p.threshold, p.evaluation.tp, p.evaluation.fp,
                       p.evaluation.fn, p.precision, p.recall] for p in points]
        points = pooled(per_sequence) if len(sequences) > 1 else next(iter(per_sequence.values()))
        label = f"{config.label()} ({'all sequences' if len(sequences) > 1 else sequences[0].name})"
        curves[label] = [(p.threshold, p.precision, p.recall) for p in points]
        marks[label] = config.th_sim if config.th_sim is not None else scorer.threshold
    plot_pr_curves(curves, out / "pr_sweep.png", marks)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["method", "sequence", "th_sim", "TP", "FP", "FN", "precision", "recall"])
    writer.writerows(table)
    atomic_write_text(out / "pr_sweep.csv", buffer.getvalue())
    print(f"PR sweep over th_sim written to {out / 'pr_sweep.png'} and {out / 'pr_sweep.csv'}")
    return 0


def ceiling_command(args) -> int:
    from colonslam.evaluation.oracle import ceiling

    try:
        noises = [float(x) for x in str(args.noise).split(",") if x.strip()]
    except ValueError:
        raise ConfigError("--noise", f"expected comma-separated numbers, got {args.noise!r}") from None
    if not noises or any(not 0 <= n <= 1 for n in noises):
        raise ConfigError("--noise", f"noise levels must be in [0, 1], got {args.noise!r}")
    base = load_config(SLAMConfig(), args.config, args.set, table="slam")
    if args.out:
        check_output_folder(args.out)  # before the loops, not after them
    sequences = [read_sequence(path) for path in args.ceiling]  # every input checked before the first loop
    header = ["Ground truth as", "Sequence", "Noise", "AUC", "th_sim", "Nodes", "P", "R", "F0.5"]
    rows, csv_rows = [], []
    for sequence in sequences:
        for row in ceiling(sequence, base, noises).rows:
            s = row.evaluation.summary()
            th = "–" if row.th_sim is None else f"{row.th_sim:.2f}"
            rows.append([row.variant.label, row.sequence, f"{row.noise:g}", _fmt(row.auc), th, str(row.nodes),
                         _fmt(s["precision"]), _fmt(s["recall"]), _fmt(s["f05"])])
            csv_rows.append([row.key, row.sequence, row.noise, row.auc, row.th_sim, row.nodes, s["TP"], s["FP"],
                             s["TN"], s["FN"], s["precision"], s["recall"], s["f05"]])
    _print_table("Perfect-knowledge ceiling: the loop with the simulator's ground truth as L and LightGlue",
                 header, rows)
    if args.out:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(["variant", "sequence", "noise", "pair_auc", "th_sim", "nodes", "TP", "FP", "TN", "FN", "precision",
                         "recall", "f05"])
        writer.writerows(csv_rows)
        atomic_write_text(Path(args.out) / "ceiling.csv", buffer.getvalue())
        print(f"written to {Path(args.out) / 'ceiling.csv'}")
    return 0


def evaluate_command(args) -> int:
    if getattr(args, "ceiling", None):
        if args.maps or args.ablation or getattr(args, "sweep", None):
            raise ConfigError("--ceiling", "runs alone: give MAP folders, --ablation or --sweep in another command")
        return ceiling_command(args)
    if str(getattr(args, "noise", "0")) != "0":
        raise ConfigError("--noise", "only applies to --ceiling SEQUENCE...")
    if args.ablation:
        return ablation(args)
    if getattr(args, "sweep", None):
        return sweep(args)
    if not args.maps:
        raise ConfigError(None, "nothing to evaluate: give MAP folder(s), --ablation SEQUENCE... "
                                "or --sweep SEQUENCE...")
    return evaluate_maps(args)
