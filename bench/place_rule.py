"""Which LightGlue rule means "the same place"? Submap pairs of simulated colons, against the ground truth.

Trigger a localizes a submap in a node when ONE image pair gives more than th_LG matches. Two
submaps that share a strip of wall (the end of one, the start of the next) reach that easily, yet
the ground truth calls them different places (Jaccard of the wall they saw < 0.5). This bench
measures, pair of submaps by pair of submaps, how well candidate submap-level rules separate the
same place from different places, at the cpu profile's settings (XFeat + LighterGlue, 1024
keypoints, 640 px, mutual-neighbour pre-filter):

  collect   for each simulated colon, every (later, earlier) submap pair that shares wall
            (Jaccard > 0) and a seeded sample (--far-sample) of the pairs that share none: the
            3 x 3 grid of first/middle/last keyframes, each image pair's mutual-neighbour count,
            and, for the pairs the pre-filter lets through, LightGlue's matches, the USAC-MAGSAC
            fundamental inliers and the keypoint counts. JSON lines, resumable.
  report    each rule's acceptance per kind of pair (same place / different place sharing wall,
            consecutive or not / no common wall), pair-level precision, recall and F0.5, and the
            ROC AUC of each continuous score.

A pair the pre-filter drops never reaches LightGlue in the cpu loop, so it counts as 0 matches.

    python bench/place_rule.py collect --sequence runs/data/train/seed_1100 --out runs/place_rule --cache runs/cache
    python bench/place_rule.py report --out runs/place_rule
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from twoview import fundamental_inliers

from colonslam.features.prefilter import minimum_count, mutual_counts
from colonslam.features.presets import PRESETS, matcher_config
from colonslam.features.specs import TH_LG
from colonslam.io.sequence import read_sequence
from colonslam.sim.groundtruth import keyframe_covisibility_of, read_covisibility
from colonslam.topo.scoring import sample_indices

PRESET = "cpu"
INLIER_PX = (1.0, 2.0)  # per 512 px of long side


def record_file(out: Path, sequence: Path) -> Path:
    return out / f"place-{sequence.name}.jsonl"


def collect(args) -> int:
    import torch

    from colonslam.features.matching import LightGlueMatcher

    torch.set_num_threads(args.threads)
    config = dataclasses.replace(matcher_config(PRESET), batch_pairs=args.batch)
    matcher = LightGlueMatcher(PRESETS[PRESET].matcher, config, cache_dir=args.cache, device="cpu")
    root = Path(args.sequence)
    seq = read_sequence(root)
    covis = read_covisibility(root)
    place_of = {s: k for k, group in enumerate(covis.places) for s in group}
    images = [(s.id, q, s.keyframes[i]) for s in seq.submaps for q, i in enumerate(sample_indices(len(s.keyframes)))]
    index = {(s, q): n for n, (s, q, _) in enumerate(images)}
    kf_overlap = keyframe_covisibility_of(root, [kf for _, _, kf in images])
    kf_overlap = kf_overlap[0] if kf_overlap is not None else None
    rng = np.random.default_rng(args.seed)
    ids = [s.id for s in seq.submaps]
    plan = []
    for a in ids:
        for b in ids:
            if b >= a:
                continue
            jac = float(covis.overlap[a, b])
            if jac > 0 or rng.random() < args.far_sample:
                plan.append((a, b, jac))
    path = record_file(Path(args.out), root)
    path.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if path.exists():
        done = {(r["a"], r["b"]) for r in map(json.loads, path.read_text().splitlines()) if "a" in r}
    else:
        path.write_text(json.dumps({"sequence": root.name, "far_sample": args.far_sample, "submaps": len(ids),
                                    "far_pairs": sum(1 for a in ids for b in ids if b < a and covis.overlap[a, b] <= 0),
                                    "settings": matcher.settings()}) + "\n")
    start = time.perf_counter()
    feats = matcher.features([kf for _, _, kf in images])
    print(f"{root.name}: {len(images)} images ({time.perf_counter() - start:.0f} s features), {len(plan)} submap "
          f"pairs planned, {len(done)} done", flush=True)
    bound = minimum_count(matcher.threshold, matcher.prefilter)
    matched = 0
    with path.open("a") as sink:
        for n, (a, b, jac) in enumerate(plan):
            if (a, b) in done:
                continue
            grid = []
            for q in range(3):
                i = index.get((a, q))
                js = [index.get((b, j)) for j in range(3)]
                if i is None:
                    continue
                js = [j for j in js if j is not None]
                mutual = mutual_counts(feats[i].descriptors, [feats[j].descriptors for j in js],
                                       matcher.prefilter.min_similarity)
                for j, mc in zip(js, mutual.tolist()):
                    grid.append({"q": q, "r": images[j][1], "i": i, "j": j, "mutual": int(mc),
                                 "kf_overlap": None if kf_overlap is None else round(float(kf_overlap[i, j]), 4),
                                 "kp": [len(feats[i]), len(feats[j])]})
            todo = [g for g in grid if g["mutual"] >= bound]
            found = matcher.match_batch([(feats[g["i"]], feats[g["j"]]) for g in todo]) if todo else []
            matched += len(todo)
            for g, m in zip(todo, found):
                p0, p1 = feats[g["i"]].keypoints[m[:, 0]], feats[g["j"]].keypoints[m[:, 1]]
                g["lg"] = len(m)
                g["inliers"] = [fundamental_inliers(p0, p1, feats[g["i"]].image_size, px) for px in INLIER_PX]
            for g in grid:
                g.setdefault("lg", None)
            sink.write(json.dumps({"a": a, "b": b, "jaccard": round(jac, 4),
                                   "same_place": place_of.get(a, -1 - a) == place_of.get(b, -2 - b),
                                   "grid": grid}) + "\n")
            sink.flush()
            if n % 20 == 0:
                print(f"  {n}/{len(plan)} submap pairs, {matched} LightGlue pairs, "
                      f"{time.perf_counter() - start:.0f} s", flush=True)
    print(f"done: {matched} LightGlue pairs in {time.perf_counter() - start:.0f} s", flush=True)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect")
    c.add_argument("--sequence", required=True, help="a simulated sequence folder (with ground_truth/)")
    c.add_argument("--out", required=True)
    c.add_argument("--cache", default=None, help="feature cache folder (re-usable)")
    c.add_argument("--far-sample", type=float, default=0.1, help="share of the pairs with no common wall matched")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--batch", type=int, default=8, help="LightGlue pairs per call")
    c.add_argument("--threads", type=int, default=1)
    r = sub.add_parser("report")
    r.add_argument("--out", required=True)
    r.add_argument("--th", type=int, default=TH_LG, help="th_LG of the count rules")
    args = parser.parse_args()
    if args.command == "collect":
        return collect(args)
    from bench.place_rule_report import report

    return report(Path(args.out), args.th)


if __name__ == "__main__":
    sys.exit(main())
