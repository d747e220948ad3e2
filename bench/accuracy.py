"""Accuracy bench: the ceiling and the CPU-cheap rows of the paper's Table 1 on held-out colons.

Prints one row per method with the mean and the spread (standard deviation, min-max) of P, R and
F0.5 over the sequences, beside the paper's figures on real Endomapper data:

- ceilings: the loop (L + prior) with the simulator's ground truth as its scorer, at its best
  threshold: knowing the place relation (what a perfect localizer scores on these labels; anything
  below ~0.95 is a label problem), and knowing only which wall each image saw (the most an
  image-pair network such as L can score through this loop);
- retrieval (cosine) and L (network), each without and with the topological prior, at the
  checkpoint's calibrated thresholds;
- LightGlue alone and the full method (L + prior + LightGlue), with the matcher settings given by
  ``--set`` (on a CPU: ``--set matcher=xfeat+lighterglue --set lg_max_pairs=6``).

    .venv/bin/python bench/accuracy.py data/heldout/seed_* --cache-dir cache \\
        --set matcher=xfeat+lighterglue --set lg_max_pairs=6 [--checkpoint L.pt] [--markdown out.md] \\
        [--out runs/accuracy]

Each row is printed as soon as it is computed. With ``--out`` every row's map is kept there and a
rerun scores the rows already computed from their maps (the ablation's reuse rule: same sequence,
options, models and resolved settings), so a bench stopped half-way goes on where it stopped.

Use colons never used for training or calibration (the checkpoint records its seeds; the bench
refuses a sequence whose simulation seed is among them).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.config import load_config  # noqa: E402
from colonslam.evaluation.ablation import ablation_into, run_ablation, unique_names  # noqa: E402
from colonslam.evaluation.tables import (  # noqa: E402
    PAPER,
    figures_text,
    machine_description,
    markdown_table,
    pooled,
    spread_text,
    table1_variants,
)
from colonslam.features.checkpoint import DEFAULT_CHECKPOINT, read_checkpoint  # noqa: E402
from colonslam.io.sequence import read_sequence  # noqa: E402
from colonslam.sim.groundtruth import read_simulation_seed  # noqa: E402
from colonslam.topo.config import SLAMConfig  # noqa: E402
from colonslam.topo.models import Models  # noqa: E402

ROWS = table1_variants("retrieval", "retrieval+prior", "network", "network+prior", "lightglue", "full+prior")


def ceiling_rows(sequences, base: SLAMConfig) -> list[tuple[str, list]]:
    from colonslam.evaluation.oracle import CEILING_ROWS, scorer_ceiling

    return [(label, [scorer_ceiling(s, base, level) for s in sequences]) for label, level in CEILING_ROWS]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("sequences", nargs="+", help="labelled held-out sequences")
    parser.add_argument("--checkpoint", help="localization network (default: the shipped one)")
    parser.add_argument("--cache-dir", help="descriptor / feature cache")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="loop / matcher option")
    parser.add_argument("--no-lightglue", action="store_true", help="only the scorer rows (no matcher at all)")
    parser.add_argument("--no-ceiling", action="store_true", help="skip the ground-truth ceiling row")
    parser.add_argument("--markdown", help="also write the table here")
    parser.add_argument("--out", help="keep every row's map here; a rerun reuses the rows already computed")
    args = parser.parse_args(argv)
    base = load_config(SLAMConfig(), None, args.set, table="slam")
    base = dataclasses.replace(base, checkpoint=args.checkpoint or base.checkpoint, cache_dir=args.cache_dir)
    sequences = [read_sequence(p) for p in args.sequences]
    unique_names(sequences)  # two colons called seed_11 from different folders get a column each
    info = read_checkpoint(base.checkpoint or DEFAULT_CHECKPOINT).get("info", {})
    used = set(info.get("train_seeds", [])) | set(info.get("val_seeds", []))
    for path in args.sequences:
        if read_simulation_seed(Path(path)) in used:
            print(f"error: {path}: simulated with seed {read_simulation_seed(Path(path))}, which trained or "
                  f"calibrated this checkpoint", file=sys.stderr)
            return 2
    models = Models(base)
    rows = [r for r in ROWS if not (args.no_lightglue and r.mode in ("lightglue", "full"))]
    t0 = time.perf_counter()
    table: list[tuple[str, str, list]] = [] if args.no_ceiling else [
        (label, "", ev) for label, ev in ceiling_rows(sequences, base)]

    def on_row(row) -> None:
        e = row.evaluation
        print(f"  {row.sequence:>14}  {row.variant.key:<16} P {e.precision:.2f} R {e.recall:.2f} F0.5 {e.f05:.2f}"
              f"  {row.runtime_s:7.1f} s", flush=True)

    if args.out:
        result = ablation_into(args.out, sequences, base, models, on_row=on_row, variants=rows,
                               on_reused=lambda v, s, folder: print(f"  {s.name:>14}  {v.key:<16} reused from {folder}"))
    else:
        result = run_ablation(sequences, base, models, rows, on_row=on_row)
    for variant in rows:
        table.append((variant.label, variant.key, [r.evaluation for r in result.rows if r.variant == variant]))
    body = []
    for label, key, evaluations in table:
        mode, prior = (key.split("+")[0], "+prior" in key) if key else (None, None)
        paper = PAPER.get((mode, prior))
        paper_text = f"{paper[0]:.2f} / {paper[1]:.2f}" if paper and paper[0] is not None else ""
        total = pooled(evaluations)
        body.append([label.replace("  + ", "+ "), figures_text(total.precision, total.recall, total.f05),
                     spread_text(e.precision for e in evaluations), spread_text(e.recall for e in evaluations),
                     spread_text(e.f05 for e in evaluations), paper_text])
    lines = [f"{len(sequences)} held-out sequences ({', '.join(s.root.name for s in sequences)}); matcher "
             f"{base.matcher}, lg_max_pairs {base.lg_max_pairs}; {machine_description()}; "
             f"{time.perf_counter() - t0:.0f} s", "",
             *markdown_table(["Method", "pooled P / R / F0.5", "P (mean ± sd, min–max)", "R", "F0.5",
                              "paper P / R (real, GPU)"], body)]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
