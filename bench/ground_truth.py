"""Does the simulator's covisibility agree with the images? LightGlue counts against the labels.

For simulated sequences, keyframe pairs of different submaps are drawn in strata of ground-truth
keyframe covisibility (the overlap coefficient of the wall two images saw), plus every pair at a
submap boundary (the last keyframe of one submap against the first of the next: the pairs that
most often got many matches and zero overlap under the old definition). Each pair is matched and
the bench prints, per matcher:

- of pairs with more than th_LG matches, the share the ground truth calls covisible
  (target >= 95 %): a matcher that finds the same wall where the labels see none means the labels
  miss wall that the images show;
- of pairs the ground truth calls strongly covisible (overlap >= 0.5), the share that matched;
- the match count per covisibility stratum (median, 90th percentile, share above th_LG).

    .venv/bin/python bench/ground_truth.py SEQUENCE... [--matcher xfeat+lighterglue] [--pairs 200]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.features.matching import load_matcher  # noqa: E402
from colonslam.features.specs import TH_LG  # noqa: E402
from colonslam.io.sequence import read_sequence  # noqa: E402
from colonslam.sim.groundtruth import keyframe_covisibility_of  # noqa: E402

STRATA = ((0.0, 0.0), (1e-9, 0.1), (0.1, 0.3), (0.3, 0.6), (0.6, 1.0))
STRONG = 0.5


def draw_pairs(owner: np.ndarray, overlap: np.ndarray, per_stratum: int, seed: int) -> np.ndarray:
    """(N, 2) keyframe pairs of different submaps: boundary pairs and a stratified random draw."""
    rng = np.random.default_rng(seed)
    pairs = set()
    for s in range(int(owner.max())):
        pairs.add((int(np.flatnonzero(owner == s)[-1]), int(np.flatnonzero(owner == s + 1)[0])))
    a, b = np.triu_indices(len(owner), 1)
    different = owner[a] != owner[b]
    values = overlap[a, b]
    for low, high in STRATA:
        candidates = np.flatnonzero(different & (values >= low) & (values <= high))
        for i in rng.choice(candidates, size=min(per_stratum, len(candidates)), replace=False):
            pairs.add((int(a[i]), int(b[i])))
    return np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)


def agreement(counts: np.ndarray, covisibility: np.ndarray, threshold: float, th_lg: int) -> dict:
    matched = counts > th_lg
    strong = covisibility >= STRONG
    return {
        "pairs": len(counts),
        "matched": int(matched.sum()),
        "matched_covisible": float(np.mean(covisibility[matched] >= threshold)) if matched.any() else float("nan"),
        "strong": int(strong.sum()),
        "strong_matched": float(np.mean(matched[strong])) if strong.any() else float("nan"),
    }


def strata_table(counts: np.ndarray, covisibility: np.ndarray, th_lg: int) -> list[str]:
    lines = []
    for low, high in STRATA:
        inside = (covisibility >= low) & (covisibility <= high)
        if inside.any():
            n = counts[inside]
            lines.append(f"    overlap {low:4.2f}-{high:4.2f}: {inside.sum():4d} pairs, matches median "
                         f"{np.median(n):5.0f}, p90 {np.percentile(n, 90):5.0f}, above th_LG {np.mean(n > th_lg):.2f}")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequences", nargs="+", type=Path)
    parser.add_argument("--matcher", action="append", help="matcher name (repeatable; default xfeat+lighterglue)")
    parser.add_argument("--pairs", type=int, default=60, help="pairs per covisibility stratum per sequence")
    parser.add_argument("--th-lg", type=int, default=TH_LG)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    for name in args.matcher or ["xfeat+lighterglue"]:
        matcher = load_matcher(name)
        pooled_counts, pooled_cov, threshold = [], [], 0.0
        for root in args.sequences:
            sequence = read_sequence(root)
            keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
            owner = np.array([s.id for s in sequence.submaps for _ in s.keyframes])
            overlap, threshold = keyframe_covisibility_of(root, keyframes)
            pairs = draw_pairs(owner, overlap, args.pairs, args.seed)
            start = time.perf_counter()
            counts = np.array([matcher.count_matches(keyframes[a], keyframes[b]) for a, b in pairs])
            covisibility = overlap[pairs[:, 0], pairs[:, 1]]
            stats = agreement(counts, covisibility, threshold, args.th_lg)
            boundary = owner[pairs[:, 1]] == owner[pairs[:, 0]] + 1
            print(f"{name} on {root.name}: {stats['pairs']} pairs in {time.perf_counter() - start:.0f} s; "
                  f"{stats['matched']} above th_LG={args.th_lg}, {stats['matched_covisible']:.1%} of them covisible; "
                  f"{stats['strong']} strongly covisible, {stats['strong_matched']:.1%} of them matched; "
                  f"boundary pairs covisible {np.mean(covisibility[boundary] >= threshold):.1%}")
            for line in strata_table(counts, covisibility, args.th_lg):
                print(line)
            pooled_counts.append(counts)
            pooled_cov.append(covisibility)
        counts, covisibility = np.concatenate(pooled_counts), np.concatenate(pooled_cov)
        stats = agreement(counts, covisibility, threshold, args.th_lg)
        print(f"{name} pooled: {stats['matched']} pairs above th_LG, {stats['matched_covisible']:.1%} covisible "
              f"(target >= 95 %); {stats['strong']} strongly covisible, {stats['strong_matched']:.1%} matched")
    return 0


if __name__ == "__main__":
    sys.exit(main())
