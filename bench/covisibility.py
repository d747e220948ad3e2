"""Which submap pairs are "covisible"? The evidence behind the pair labels (docs/evaluation.md).

The paper labels pairs of submaps that "observe the same location". In simulation that is a
threshold on a measure of the wall two submaps saw; this bench measures, for simulated colons,
what the two detectors of the loop do as a function of that measure, and what the labels look like
for each candidate threshold:

  detectors   per bin of the overlap coefficient |A n B| / min(|A|, |B|) of two submaps' walls
              (later submap against earlier one): how often L alone fires (score_L of the later
              submap against the earlier one alone, the loop's vote, above the checkpoint's
              th_sim), and, from ``bench/place_rule.py collect`` records when given, how often
              LightGlue passes th_LG on one image pair of the 3 x 3 first/middle/last grid (the
              paper's rule) and on two (the cpu profile's rule);
  labels      per candidate relation (overlap coefficient >= t, and the earlier Jaccard >= 0.5):
              covisible pairs, submaps with an earlier covisible one (revisits to find), the
              partition export's places, its largest place and the widest spread of a place's
              camera positions along the colon (chaining would show as a place spanning a segment).

    python bench/covisibility.py runs/heldout/seed_* --place-records runs/place_rule --cache-dir runs/cache
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.features.specs import TH_LG  # noqa: E402
from colonslam.io.model import CovisibilityLabels  # noqa: E402
from colonslam.io.sequence import read_sequence  # noqa: E402
from colonslam.sim.groundtruth import (  # noqa: E402
    covisible_pairs,
    jaccard,
    overlap_coefficient,
    read_ground_truth,
    submap_walls,
)
from colonslam.topo.config import SLAMConfig  # noqa: E402
from colonslam.topo.models import Models  # noqa: E402
from colonslam.topo.rules import member_scores  # noqa: E402

BINS = (0.0, 1e-9, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0 + 1e-9)
CANDIDATES = (("overlap", 0.2), ("overlap", 0.3), ("overlap", 0.4), ("overlap", 0.5), ("overlap", 0.6),
              ("overlap", 0.7), ("jaccard", 0.5))


def wall_measures(root: Path) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    truth = read_ground_truth(root)
    cells = truth.keyframe_cells()
    owner = np.array([k["submap"] for k in truth.keyframes])
    walls = submap_walls(cells.incidence(), owner, len(truth.submaps))
    return overlap_coefficient(walls), jaccard(walls), truth.submaps


def l_scores(sequence, scorer) -> np.ndarray:
    """(S, S): score_L of submap j (row) against submap i alone (column), for i < j."""
    descriptors = [np.asarray(scorer.describe(s.keyframes), np.float32) for s in sequence.submaps]
    n = len(descriptors)
    out = np.full((n, n), np.nan)
    for j in range(n):
        for i in range(j):
            sim = np.asarray(scorer.similarity(descriptors[j], descriptors[i]), np.float32)
            out[j, i] = member_scores(sim, [sim.shape[1]], 3)[0]
    return out


def lightglue_passes(records: Path, name: str, th: int, image_pairs: np.ndarray
                     ) -> dict[tuple[int, int], tuple[bool, bool]]:
    """Per submap pair, whether one / two grid image pairs passed th_LG; ``image_pairs`` (bins x 2)
    accumulates image pairs matched and passing by the wall overlap of the two images."""
    path = records / f"place-{name}.jsonl"
    if not path.is_file():
        return {}
    out = {}
    for line in path.read_text().splitlines()[1:]:
        r = json.loads(line)
        passing = 0
        for g in r["grid"]:
            ok = (g.get("lg") or 0) > th  # a pair the pre-filter dropped never reaches LightGlue: 0 matches
            passing += ok
            if g.get("kf_overlap") is not None:
                image_pairs[bin_of(g["kf_overlap"])] += (1, ok)
        out[(r["a"], r["b"])] = (passing >= 1, passing >= 2)
    return out


def bin_of(value: float) -> int:
    return int(np.searchsorted(BINS, value, side="right") - 1)


def bin_label(k: int) -> str:
    if k == 0:
        return "0"
    return f"{BINS[k]:.1f}-{min(BINS[k + 1], 1.0):.1f}" if k > 1 else "(0-0.1)"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequences", nargs="+")
    parser.add_argument("--place-records", type=Path, help="folder of bench/place_rule.py collect records")
    parser.add_argument("--cache-dir")
    parser.add_argument("--th-lg", type=int, default=TH_LG)
    parser.add_argument("--checkpoint")
    args = parser.parse_args()
    scorer = Models(SLAMConfig(cache_dir=args.cache_dir, checkpoint=args.checkpoint, device="cpu")).scorer("network")
    th_sim = float(scorer.threshold)
    l_fired = np.zeros(len(BINS) - 1)
    l_total = np.zeros(len(BINS) - 1)
    lg = np.zeros((len(BINS) - 1, 3))  # pairs matched, passing one pair, passing two
    image_pairs = np.zeros((len(BINS) - 1, 2))  # image pairs matched, passing th_LG
    label_rows = {c: np.zeros(5) for c in CANDIDATES}  # pairs, revisits, places, largest, widest
    for root in map(Path, args.sequences):
        sequence = read_sequence(root)
        over, jac, submaps = wall_measures(root)
        scores = l_scores(sequence, scorer)
        passes = lightglue_passes(args.place_records, root.name, args.th_lg, image_pairs) if args.place_records else {}
        n = len(sequence)
        for j in range(n):
            for i in range(j):
                k = bin_of(over[j, i])
                l_total[k] += 1
                l_fired[k] += scores[j, i] > th_sim
                if (j, i) in passes:
                    one, two = passes[(j, i)]
                    lg[k] += (1, one, two)
        for measure, t in CANDIDATES:
            matrix = over if measure == "overlap" else jac
            labels = CovisibilityLabels.from_pairs(covisible_pairs(matrix, t), n)
            spans = [max(submaps[m]["centerline_s"][1] for m in p) - min(submaps[m]["centerline_s"][0] for m in p)
                     for p in labels.places]
            row = label_rows[(measure, t)]
            row += (len(labels.pair_list()), sum(not labels.is_place_start(s) for s in range(n)), len(labels.places),
                    0, 0)
            row[3] = max(row[3], max((len(p) for p in labels.places), default=0))
            row[4] = max(row[4], max(spans, default=0.0))
        print(f"{root.name}: {n} submaps", flush=True)
    print(f"\nDetectors against the overlap coefficient of two submaps' walls ({len(args.sequences)} colons; "
          f"L at th_sim {th_sim:.3f}, LightGlue at th_LG {args.th_lg})")
    print("| overlap | submap pairs | L fires | LightGlue pairs matched | passes (1 image pair) | passes (2) |")
    print("|---|---:|---:|---:|---:|---:|")
    for k in range(len(BINS) - 1):
        if not l_total[k]:
            continue
        lg_cells = (f"{int(lg[k, 0])} | {lg[k, 1] / lg[k, 0]:.2f} | {lg[k, 2] / lg[k, 0]:.2f}" if lg[k, 0]
                    else "0 | – | –")
        print(f"| {bin_label(k)} | {int(l_total[k])} | {l_fired[k] / l_total[k]:.2f} | {lg_cells} |")
    if image_pairs[:, 0].any():
        print("\nImage pairs of those grids: LightGlue passing th_LG by the overlap of the wall the two images saw "
              "(the image-level oracle's PASS_RATE)")
        print("| image overlap | image pairs | passes |")
        print("|---|---:|---:|")
        for k in range(len(BINS) - 1):
            if image_pairs[k, 0]:
                print(f"| {bin_label(k)} | {int(image_pairs[k, 0])} | {image_pairs[k, 1] / image_pairs[k, 0]:.3f} |")
    print("\nLabels per candidate relation (summed over the colons; largest place and widest spread: the maximum)")
    print("| relation | covisible pairs | revisits to find | places | largest place | widest place (mm along the colon) |")
    print("|---|---:|---:|---:|---:|---:|")
    for (measure, t), row in label_rows.items():
        print(f"| {measure} >= {t:.1f} | {int(row[0])} | {int(row[1])} | {int(row[2])} | {int(row[3])} | {row[4]:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
