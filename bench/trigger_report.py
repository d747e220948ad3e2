"""Tables from the pair records of ``bench/trigger.py collect`` (see that script's docstring)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from colonslam.features.specs import TH_LG

FLOORS = (0.0, 0.5, 0.6, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95)
INLIER_PX = (0.5, 1.0, 2.0, 4.0)
MAX_DROPPED = 0.01  # of the pairs LightGlue accepts


def load(path: Path) -> list[dict]:
    """Records LightGlue ran on, each with ``w``: how many candidate pairs of its stratum it stands for."""
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    total, seen = defaultdict(int), defaultdict(int)
    for r in records:
        total[r["strong"]] += 1
        seen[r["strong"]] += r["lg"] is not None
    out = [r for r in records if r["lg"] is not None]
    for r in out:
        r["w"] = total[r["strong"]] / seen[r["strong"]]
    return out


def sources(out: Path) -> dict[str, dict[str, list[dict]]]:
    """preset -> source -> records (adaptive runs under preset '<preset>-adaptive')."""
    found: dict[str, dict[str, list[dict]]] = defaultdict(dict)
    for path in sorted(out.glob("pairs-*.jsonl")):
        stem = path.stem[len("pairs-"):]
        adaptive = stem.endswith("-adaptive")
        stem = stem.removesuffix("-adaptive")
        source, preset = stem.rsplit("-", 1)
        records = load(path)
        if records:
            found[preset + ("-adaptive" if adaptive else "")][source] = records
    return found


def dropped_share(records: list[dict], floor: int, ratio: float, th: int) -> tuple[float, float, float]:
    """(accepted pairs dropped / accepted, all pairs dropped / all, weighted accepted count)."""
    w = np.array([r["w"] for r in records])
    lg = np.array([r["lg"] for r in records])
    mutual = np.array([r["mutual"][floor] for r in records])
    accepted = lg > th
    drop = mutual < np.ceil(ratio * th)
    acc = float(w[accepted].sum())
    return (float(w[accepted & drop].sum()) / acc if acc else float("nan"), float(w[drop].sum() / w.sum()), acc)


def largest_ratio(by_source: dict[str, list[dict]], floor: int, th: int) -> float:
    """The largest ratio (0.01 steps) dropping <= MAX_DROPPED of accepted pairs in every source."""
    best = 0.0
    for ratio in np.arange(0.01, 3.0, 0.01):
        if all(not dropped_share(r, floor, ratio, th)[0] > MAX_DROPPED for r in by_source.values()):
            best = round(float(ratio), 2)
        else:
            break
    return best


def prefilter_table(preset: str, by_source: dict[str, list[dict]], th: int) -> list[str]:
    names = sorted(by_source)
    lines = [(f"\n### pre-filter, {preset}, th_LG = {th}: largest bound dropping <= 1 % of LightGlue-accepted "
              f"pairs in every source"),
             "| cosine floor | ratio | mutual needed | " + " | ".join(f"{n}: accepted dropped / LightGlue calls saved"
                                                            for n in names) + " |",
             "|---|---|---|" + "---|" * len(names)]
    for k, floor in enumerate(FLOORS):
        ratio = largest_ratio(by_source, k, th)
        cells = []
        for n in names:
            frr, saved, acc = dropped_share(by_source[n], k, ratio, th)
            cells.append(f"{100 * frr:.1f} % of {acc:.0f} / {100 * saved:.1f} %")
        lines.append(f"| {floor} | {ratio:.2f} | {int(np.ceil(ratio * th))} | " + " | ".join(cells) + " |")
    return lines


def adaptive_table(preset: str, exact: dict[str, list[dict]], adaptive: dict[str, list[dict]], th: int) -> list[str]:
    lines = [f"\n### adaptive LightGlue (depth 0.95, width 0.99) against {preset}, th_LG = {th}",
             ("| source | pairs | same decision | accepted by exact, rejected by adaptive | reverse | "
              "count ratio (median) | time ratio |"), "|---|---|---|---|---|---|---|"]
    for name in sorted(adaptive):
        ref = {(r["i"], r["j"]): r for r in exact.get(name, [])}
        both = [(ref[(r["i"], r["j"])], r) for r in adaptive[name] if (r["i"], r["j"]) in ref]
        if not both:
            continue
        same = sum((a["lg"] > th) == (b["lg"] > th) for a, b in both)
        lost = sum(a["lg"] > th >= b["lg"] for a, b in both)
        gained = sum(b["lg"] > th >= a["lg"] for a, b in both)
        ratio = np.median([b["lg"] / a["lg"] for a, b in both if a["lg"]])
        time_ratio = sum(b["lg_s"] for _, b in both) / sum(a["lg_s"] for a, _ in both)
        lines.append(f"| {name} | {len(both)} | {100 * same / len(both):.1f} % | {lost} | {gained} | {ratio:.2f} "
                     f"| {time_ratio:.2f} |")
    return lines


SAME_WALL = 0.3  # the simulator's covisibility threshold (overlap coefficient of the wall seen)


def same_place(record: dict, overlap: dict | None) -> bool | None:
    """Real: the same exploration or not. Simulated: the two images share >= 30 % of the wall one
    of them saw (same), or none (different); pairs in between are left out."""
    if record["ga"] in ("seq_a", "seq_b"):
        return record["ga"] == record["gb"]
    if overlap is None:
        return None
    value = overlap.get(f"{record['i']},{record['j']}", 0.0)
    return True if value >= SAME_WALL else (False if value == 0 else None)


def auc(pos: np.ndarray, neg: np.ndarray, wpos: np.ndarray, wneg: np.ndarray) -> float:
    """Weighted probability that a same-place pair outscores a different-place pair (ties half)."""
    order = np.argsort(neg)
    neg, wneg = neg[order], wneg[order]
    below = np.searchsorted(neg, pos, side="left")
    upto = np.searchsorted(neg, pos, side="right")
    cum = np.concatenate([[0.0], np.cumsum(wneg)])
    wins = cum[below] + 0.5 * (cum[upto] - cum[below])
    return float((wpos * wins).sum() / (wpos.sum() * wneg.sum()))


def separation_table(preset: str, by_source: dict[str, list[dict]], overlaps: dict) -> list[str]:
    lines = [f"\n### same vs different place, {preset}: raw matches vs USAC-MAGSAC fundamental inliers",
             ("| source | count | same pairs | different pairs | AUC | different: p99 / max | same: median | "
              "threshold at 1 % of different | same pairs above it |"), "|---|---|---|---|---|---|---|---|---|"]
    for name in sorted(by_source):
        recs = [(r, same_place(r, overlaps.get(name))) for r in by_source[name]]
        recs = [(r, s) for r, s in recs if s is not None]
        if not recs:
            continue
        kinds = [("matches", lambda r: r["lg"])] + [(f"inliers {px} px", lambda r, k=k: r["inliers"][k])
                                                     for k, px in enumerate(INLIER_PX)]
        for kind, value in kinds:
            pos = np.array([value(r) for r, s in recs if s], float)
            neg = np.array([value(r) for r, s in recs if not s], float)
            wpos = np.array([r["w"] for r, s in recs if s])
            wneg = np.array([r["w"] for r, s in recs if not s])
            if not len(pos) or not len(neg):
                continue
            order = np.argsort(neg)
            cum = np.cumsum(wneg[order]) / wneg.sum()
            p99 = float(neg[order][np.searchsorted(cum, 0.99)])
            above = float(wpos[pos > p99].sum() / wpos.sum())
            lines.append(f"| {name} | {kind} | {len(pos)} | {len(neg)} | {auc(pos, neg, wpos, wneg):.3f} | "
                         f"{p99:.0f} / {neg.max():.0f} | {np.median(pos):.0f} | > {p99:.0f} | {100 * above:.1f} % |")
    return lines


def report(out: Path, thresholds: dict[str, list[int]] | None = None, overlap_files: dict[str, Path] | None = None
           ) -> int:
    found = sources(out)
    overlaps = {name: json.loads(Path(path).read_text()) for name, path in (overlap_files or {}).items()}
    lines = [f"pair records in {out}"]
    for preset, by_source in sorted(found.items()):
        if preset.endswith("-adaptive"):
            continue
        for th in (thresholds or {}).get(preset, [TH_LG]):
            lines += prefilter_table(preset, by_source, th)
            if preset + "-adaptive" in found:
                lines += adaptive_table(preset, by_source, found[preset + "-adaptive"], th)
        lines += separation_table(preset, by_source, overlaps)
    print("\n".join(lines))
    return 0
