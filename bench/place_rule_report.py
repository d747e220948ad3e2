"""Tables from the submap-pair records of ``bench/place_rule.py collect`` (see that script's docstring)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from colonslam.features.specs import TH_LG

KINDS = ("same, consecutive", "same, revisit", "different, consecutive, shared wall",
         "different, shared wall", "different, no common wall")


def load(out: Path) -> list[dict]:
    """Submap-pair records of every colon, each with its kind and weight (far pairs were sampled)."""
    pairs = []
    for path in sorted(out.glob("place-*.jsonl")):
        lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        header, records = lines[0], lines[1:]
        far = [r for r in records if r["jaccard"] <= 0]
        far_weight = header["far_pairs"] / len(far) if far else 0.0
        for r in records:
            r["colon"] = header["sequence"]
            consecutive = r["a"] == r["b"] + 1
            if r["same_place"]:
                r["kind"] = KINDS[0] if consecutive else KINDS[1]
            elif r["jaccard"] > 0:
                r["kind"] = KINDS[2] if consecutive else KINDS[3]
            else:
                r["kind"] = KINDS[4]
            r["w"] = far_weight if r["jaccard"] <= 0 else 1.0
            pairs.append(r)
    return pairs


def grid(r: dict, key: str = "lg", index: int | None = None) -> np.ndarray:
    """(query keyframes, map keyframes) of a value; 0 where the pre-filter kept LightGlue from running."""
    g = np.zeros((3, 3))
    for c in r["grid"]:
        v = c.get(key)
        if v is None:
            continue
        g[c["q"], c["r"]] = v[index] if index is not None else v
    return g


def kth_query(g: np.ndarray, k: int) -> float:
    """The k-th best query keyframe's best count: > T means k query keyframes each have a pair over T."""
    per_query = np.sort(g.max(axis=1))[::-1]
    return float(per_query[k - 1]) if len(per_query) >= k else 0.0


def normalised(r: dict) -> float:
    best = 0.0
    for c in r["grid"]:
        if c.get("lg"):
            best = max(best, c["lg"] / max(1, min(c["kp"])))
    return best


SCORES: dict[str, Callable[[dict], float]] = {
    "best pair (current)": lambda r: grid(r).max(),
    "2nd query keyframe": lambda r: kth_query(grid(r), 2),
    "3rd query keyframe": lambda r: kth_query(grid(r), 3),
    "2nd best pair": lambda r: float(np.sort(grid(r).ravel())[-2]),
    "mean of 9 pairs": lambda r: float(grid(r).mean()),
    "best pair / keypoints": normalised,
    "best inliers 1 px": lambda r: grid(r, "inliers", 0).max(),
    "best inliers 2 px": lambda r: grid(r, "inliers", 1).max(),
    "2nd query kf, inliers 2 px": lambda r: kth_query(grid(r, "inliers", 1), 2),
}
THRESHOLDS = {
    "best pair (current)": (100, 125, 150, 175, 200, 300, 400),
    "2nd query keyframe": (50, 75, 100, 150, 200),
    "3rd query keyframe": (50, 100, 150),
    "2nd best pair": (50, 75, 100, 125, 150, 200),
    "mean of 9 pairs": (50, 100, 150),
    "best pair / keypoints": (0.1, 0.2, 0.3, 0.4),
    "best inliers 1 px": (50, 100, 150, 200, 300),
    "best inliers 2 px": (100, 150, 200, 300),
    "2nd query kf, inliers 2 px": (50, 75, 100, 150),
}


def auc(pos: np.ndarray, neg: np.ndarray, wneg: np.ndarray) -> float:
    """Weighted ROC AUC (ties count half)."""
    if not len(pos) or not len(neg):
        return float("nan")
    total = 0.0
    for p in pos:
        total += float((wneg * ((neg < p) + 0.5 * (neg == p))).sum())
    return total / (len(pos) * float(wneg.sum()))


def f_half(p: float, r: float) -> float:
    return 1.25 * p * r / (0.25 * p + r) if p + r > 0 else 0.0


def report(out: Path, th: int = TH_LG) -> int:
    pairs = load(out)
    if not pairs:
        print(f"no records in {out}")
        return 1
    colons = sorted({r["colon"] for r in pairs})
    w = np.array([r["w"] for r in pairs])
    kind = np.array([r["kind"] for r in pairs])
    same = np.array([r["same_place"] for r in pairs])
    wall = np.array([r["jaccard"] > 0 for r in pairs])
    print(f"colons: {', '.join(colons)}; submap pairs recorded: {len(pairs)} "
          f"(different places with no common wall sampled, weighted back to {w[kind == KINDS[4]].sum():.0f})")
    print("pairs per kind: " + "; ".join(f"{k}: {int(round(w[kind == k].sum()))}" for k in KINDS))
    print("\n| score | AUC same vs all different | AUC same vs different sharing wall | "
          "AUC same vs consecutive different |")
    print("|---|---:|---:|---:|")
    values = {name: np.array([f(r) for r in pairs]) for name, f in SCORES.items()}
    for name, v in values.items():
        print(f"| {name} | {auc(v[same], v[~same], w[~same]):.3f} | "
              f"{auc(v[same], v[~same & wall], w[~same & wall]):.3f} | "
              f"{auc(v[same], v[kind == KINDS[2]], w[kind == KINDS[2]]):.3f} |")
    print("\nShare of each kind of submap pair the rule accepts; P / R / F0.5 over the pairs (weighted)")
    print("| rule | " + " | ".join(KINDS) + " | P | R | F0.5 |")
    print("|---|" + "---:|" * (len(KINDS) + 3))
    rows = []
    for name, v in values.items():
        for t in THRESHOLDS[name]:
            accept = v > t
            shares = [float(w[accept & (kind == k)].sum() / w[kind == k].sum()) if (kind == k).any() else float("nan")
                      for k in KINDS]
            tp, fp = float(w[accept & same].sum()), float(w[accept & ~same].sum())
            p = tp / (tp + fp) if tp + fp else float("nan")
            rc = tp / float(w[same].sum()) if same.any() else float("nan")
            rows.append((name, t, shares, p, rc, f_half(p, rc) if p == p else float("nan")))
            print(f"| {name} > {t:g} | " + " | ".join(f"{s:.2f}" for s in shares) +
                  f" | {p:.2f} | {rc:.2f} | {rows[-1][5]:.2f} |")
    print("\nPer colon, at the current rule and the best rule of each score (by pooled F0.5):")
    best = {}
    for name, t, *_, f in rows:
        if f == f and (name not in best or f > best[name][1]):
            best[name] = (t, f)
    for name, (t, f) in sorted(best.items(), key=lambda x: -x[1][1]):
        cells = []
        for colon in colons:
            m = np.array([r["colon"] == colon for r in pairs])
            accept = (values[name] > t) & m
            tp, fp = float(w[accept & same].sum()), float(w[accept & ~same].sum())
            fn = float(w[m & same].sum()) - tp
            cells.append(f"{colon} TP {tp:.0f} FP {fp:.0f} FN {fn:.0f}")
        print(f"- {name} > {t:g} (F0.5 {f:.2f}): " + "; ".join(cells))
    return 0
