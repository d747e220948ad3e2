"""The loop's rules side by side: pooled P / R / F0.5 of saved ablation runs, beside their ceilings.

Each ``--run LABEL=DIR`` is the ``--out`` of ``colonslam evaluate --ablation`` (its maps under
``DIR/maps/<sequence>/<row>/``), each ``--ceiling LABEL=DIR`` the ``--out`` of ``colonslam
evaluate --ceiling``. Every map is scored again against its sequence's own labels (pairs when the
sequence has them), so runs made with other settings are compared on one protocol, on the colons
that every run of a row has (a run stopped early compares on the colons it finished; the ceilings
too). Prints one markdown table: per row and run the pooled figures and the per-colon spread of F0.5.

    colonslam evaluate --ablation runs/heldout/* --rows network+prior,lightglue+prior,full+prior \\
        --set acceptance=best --out runs/abl_best
    colonslam evaluate --ablation runs/heldout/* --rows network+prior,lightglue+prior,full+prior --out runs/abl_maj
    colonslam evaluate --ceiling runs/heldout/* --out runs/ceil_majority
    python bench/loop_rules.py --run "paper's loop=runs/abl_best" --run "default=runs/abl_maj" \\
        --ceiling "ceiling=runs/ceil_majority"
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.evaluation.maps import score_map  # noqa: E402
from colonslam.evaluation.metrics import f_beta, precision, recall  # noqa: E402

ROWS = ("network+prior", "lightglue+prior", "full+prior")
CEILING_KEYS = {"network+prior": ("submap/network+prior", "keyframe/network+prior"),
                "lightglue+prior": ("submap/lightglue+prior", "keyframe/lightglue"),
                "full+prior": ("submap/full+prior", "keyframe/full+prior")}


def labelled(pairs: list[str]) -> list[tuple[str, Path]]:
    out = []
    for item in pairs:
        label, _, folder = item.partition("=")
        out.append((label, Path(folder)))
    return out


def pooled(counts: list[tuple[int, int, int]]) -> tuple[float, float, float]:
    tp, fp, fn = (sum(c[k] for c in counts) for k in range(3))
    p, r = precision(tp, fp), recall(tp, fn)
    return p, r, f_beta(p, r)


def fmt(x: float) -> str:
    return "–" if math.isnan(x) else f"{x:.2f}"


def run_counts(folder: Path, row: str) -> dict[str, tuple[int, int, int]]:
    out = {}
    for seq in sorted((folder / "maps").iterdir()):
        map_dir = seq / row
        if (map_dir / "map.json").is_file():
            e = score_map(map_dir).evaluation
            out[seq.name] = (e.tp, e.fp, e.fn)
    return out


def ceiling_counts(folder: Path, key: str) -> dict[str, tuple[int, int, int]]:
    out = {}
    with open(folder / "ceiling.csv", newline="") as handle:
        for r in csv.DictReader(handle):
            if r["variant"] == key and float(r["noise"]) == 0.0:
                out[r["sequence"]] = (int(r["TP"]), int(r["FP"]), int(r["FN"]))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", action="append", default=[], help="LABEL=ablation output folder")
    parser.add_argument("--ceiling", action="append", default=[], help="LABEL=ceiling output folder")
    args = parser.parse_args()
    print("| row | run | colons | P | R | F0.5 | F0.5 per colon (mean ± sd, min-max) | TP / FP / FN |")
    print("|---|---|---:|---:|---:|---:|---|---:|")
    for row in ROWS:
        runs = [(label, run_counts(folder, row)) for label, folder in labelled(args.run)]
        runs = [(label, counts) for label, counts in runs if counts]
        common = set.intersection(*(set(c) for _, c in runs)) if runs else set()  # the same colons for every run
        for label, counts in runs:
            counts = {name: c for name, c in counts.items() if name in common}
            if not counts:
                continue
            p, r, f = pooled(list(counts.values()))
            per = [f_beta(precision(tp, fp), recall(tp, fn)) for tp, fp, fn in counts.values()]
            per = [0.0 if math.isnan(x) else x for x in per]
            tp, fp, fn = (sum(c[k] for c in counts.values()) for k in range(3))
            print(f"| {row} | {label} | {len(counts)} | {fmt(p)} | {fmt(r)} | {fmt(f)} | "
                  f"{np.mean(per):.2f} ± {np.std(per):.2f} ({min(per):.2f}-{max(per):.2f}) | {tp} / {fp} / {fn} |")
        for label, folder in labelled(args.ceiling):
            for level, key in zip(("place", "per image"), CEILING_KEYS[row]):
                counts = {n: c for n, c in ceiling_counts(folder, key).items() if not common or n in common}
                level += " (no prior)" if key.endswith("lightglue") else ""
                if counts:
                    p, r, f = pooled(list(counts.values()))
                    tp, fp, fn = (sum(c[k] for c in counts.values()) for k in range(3))
                    print(f"| {row} | {label}, {level} | {len(counts)} | {fmt(p)} | {fmt(r)} | {fmt(f)} | | "
                          f"{tp} / {fp} / {fn} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
