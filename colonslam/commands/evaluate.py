"""``colonslam evaluate``: score maps against labels, run the ablation table, sweep th_sim, the ground-truth ceiling.

The protocol is described in docs/evaluation.md; the work is in ``evaluation.maps``,
``evaluation.ablation``, ``evaluation.sweep`` and ``evaluation.oracle``. This module reads the options and prints.
"""

from __future__ import annotations

from pathlib import Path

from colonslam.config import load_config
from colonslam.errors import ConfigError, SequenceError
from colonslam.evaluation.tables import format_value
from colonslam.io.atomic import atomic_write_text
from colonslam.io.paths import check_output_folder, check_regular_file
from colonslam.io.sequence import read_sequence
from colonslam.topo.config import SLAMConfig


def _print_table(title: str, header: list[str], rows: list[list[str]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for i, name in enumerate(header):
        table.add_column(name, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    Console().print(table)


def need_out(args, message: str) -> None:
    if not args.out:
        raise ConfigError("--out", message)
    check_output_folder(args.out)


def loop_inputs(args, paths: list[str]) -> tuple[SLAMConfig, list]:
    """The loop's configuration and every input sequence, each checked before the first loop runs."""
    base = load_config(SLAMConfig(), args.config, args.set, table="slam")
    return base, [read_sequence(path) for path in paths]


def evaluate_maps(args) -> int:
    from colonslam.evaluation.maps import score_map, write_scores

    if args.out:
        check_output_folder(args.out)
    if args.labels:  # a folder was reported as a labels file that "does not exist"
        check_regular_file(args.labels, SequenceError, "labels file")
    scores = [score_map(map_dir, args.labels) for map_dir in args.maps]
    rows, notes = [], []
    for score in scores:
        s, tmap = score.evaluation.summary(), score.tmap
        rows.append([score.name, str(tmap.num_submaps), str(len(tmap.nodes)), str(s["TP"]), str(s["FP"]),
                     str(s["TN"]), str(s["FN"]), *(format_value(s[k], 3) for k in ("precision", "recall", "f05"))])
        false = score.false_localizations
        notes.append(f"{score.name}: false localizations per node" if false else
                     f"{score.name}: no false localizations")
        notes += [f"  node {n}: submap(s) {', '.join(map(str, wrong))} wrongly merged (node holds {tmap.nodes[n]})"
                  for n, wrong in false.items()]
    _print_table("Precision / recall (protocol: docs/evaluation.md)",
                 ["Map", "Submaps", "Nodes", "TP", "FP", "TN", "FN", "P", "R", "F0.5"], rows)
    print("\n".join(notes))
    if args.out:
        print(f"written to {write_scores(scores, args.out)}")
    return 0


def ablation(args) -> int:
    from rich.console import Console

    from colonslam.commands.common import executor_from_args
    from colonslam.evaluation.ablation import ablation_into, run_ablation
    from colonslam.evaluation.tables import machine_description, select_variants, table_rows
    from colonslam.progress import progress_bar
    from colonslam.topo.models import Models

    need_out(args, "the ablation needs --out DIR for its CSV and Markdown tables")
    variants = select_variants(args.rows)
    base, sequences = loop_inputs(args, args.ablation)
    console = Console(stderr=True)

    def on_row(row) -> None:
        s = row.evaluation.summary()
        console.print(f"{row.sequence:>12}  {row.variant.key:<16} P {format_value(s['precision'], 3)}  "
                      f"R {format_value(s['recall'], 3)}  {row.nodes:>3} nodes  {row.runtime_s:7.1f} s")

    executor = executor_from_args(args, ray_by_default=False, log=console.print)
    progress = progress_bar(console=console)
    task = progress.add_task("Table 1", total=len(variants) * sum(len(s) for s in sequences))
    names = [s.name for s in sequences]

    def on_progress(variant, sequence, submaps: int) -> None:
        """The bar names the row and the sequence; its ETA counts submaps over all rows."""
        row = variants.index(variant) + 1
        progress.update(task, advance=submaps, description=f"row {row}/{len(variants)} {variant.key}",
                        status=f"{sequence.name} ({names.index(sequence.name) + 1}/{len(sequences)})")

    def runner(sequences, base, models, **callbacks):
        return run_ablation(sequences, base, models, on_progress=on_progress, **callbacks)

    if executor.name != "sequential":  # each sequence's rows as one task (row runtimes then share the machine)
        from colonslam.evaluation.ablation_tasks import ablation_over

        def runner(sequences, base, models, variants, **callbacks):
            return ablation_over(executor, sequences, base, variants, **callbacks)

    with progress:
        result = ablation_into(args.out, sequences, base, Models(base), runner, on_row, variants=variants,
                               on_reused=lambda v, s, folder: console.print(f"{s.name:>12}  {v.key:<16} reused "
                                                                            f"from {folder}"))
    header, body = table_rows(result)
    _print_table(f"Ablation (paper's Table 1) · {machine_description()}", header, body)
    out = Path(args.out)
    print(f"tables written to {out / 'ablation.csv'} and {out / 'ablation.md'}")
    return 0


def sweep(args) -> int:
    from colonslam.evaluation.sweep import sweep_into
    from colonslam.topo.models import Models

    need_out(args, "the sweep needs --out DIR for its PNG and CSV")
    modes = [m.strip() for m in args.sweep_modes.split(",") if m.strip()]
    base, sequences = loop_inputs(args, args.sweep)
    png, table = sweep_into(args.out, sequences, base, modes, Models(base))
    print(f"PR sweep over th_sim written to {png} and {table}")
    return 0


def ceiling_command(args) -> int:
    from colonslam.evaluation.oracle import CEILING_HEADER, ceiling, ceiling_csv, ceiling_table, parse_noises

    noises = parse_noises(args.noise)
    base = load_config(SLAMConfig(), args.config, args.set, table="slam")
    if args.out:
        check_output_folder(args.out)  # before the loops, not after them
    sequences = [read_sequence(path) for path in args.ceiling]  # every input checked before the first loop
    rows = [row for sequence in sequences for row in ceiling(sequence, base, noises).rows]
    _print_table("Perfect-knowledge ceiling: the loop with the simulator's ground truth as L and LightGlue",
                 CEILING_HEADER, ceiling_table(rows))
    if args.out:
        atomic_write_text(Path(args.out) / "ceiling.csv", ceiling_csv(rows))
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
