"""The LightGlue trigger measured pair by pair: pre-filter, adaptive LightGlue, two-view inliers.

For every image pair the loop could try (first / middle / last keyframe of each submap, against
those of every *other* submap), this records LightGlue's match count with the paper's settings,
the mutual-nearest-neighbour counts the pre-filter would see (at several cosine floors), the
USAC-MAGSAC inliers of those matches and, with ``--adaptive``, LightGlue's count with its early
stoppers on. Records go to a JSON-lines file per (source, preset), written as they come, so a
stopped run resumes where it stopped; the report reads them back:

  pre-filter   for each cosine floor, the ratio that drops <= 1 % of LightGlue-accepted pairs,
               and the share of LightGlue calls it saves;
  adaptive     agreement of accept / reject with early stopping on, and its speed-up;
  inliers      how well raw matches and inliers separate the same place from different places
               (simulated: labels' covisible submaps; real: within an exploration vs across two).

With ``--sample`` below 1, only the pairs that may be accepted (they share wall by the simulator's
poses, ``--overlap``, or are among the ``--top`` share with the most mutual neighbours) all go to
LightGlue; the others go at the rate ``--sample`` (seeded); the report weights them back, so the false-rejection
estimate stays unbiased while the hopeless majority costs a fraction of its LightGlue time.
Pairs are matched in a fixed pseudo-random order, so a run stopped early (or ``--limit``) is a
uniform sample of each stratum, and runs of two settings share their first pairs.

    python bench/trigger.py collect --source sim:runs/demo --preset cpu --out runs/trigger
    python bench/trigger.py collect --source real --preset paper --out runs/trigger --limit 600
    python bench/trigger.py report --out runs/trigger
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from twoview import fundamental_inliers

from colonslam.features.prefilter import mutual_counts
from colonslam.features.presets import PRESETS, matcher_config
from colonslam.features.specs import TH_LG
from colonslam.io.sequence import read_sequence
from colonslam.topo.scoring import sample_indices

REAL = Path(os.environ.get("COLONSLAM_SHARED", REPO.parent / "shared")) / "data" / "endomapper_keyframes"
SIMILARITY_FLOORS = (0.0, 0.5, 0.6, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95)
INLIER_PX = (0.5, 1.0, 2.0, 4.0)  # per 512 px of long side


def images_of(source: str) -> list[tuple[str, int, object]]:
    """(group, submap index, keyframe) of the images the loop tries; group = exploration."""
    if source == "real":
        out = []
        for group in ("seq_a", "seq_b"):
            seq = read_sequence(REAL / group)
            for s in seq.submaps:
                out += [(group, s.id if group == "seq_a" else 100 + s.id, kf) for kf in s.keyframes]
        return out
    seq = read_sequence(source.split(":", 1)[1])
    return [(seq.name, s.id, s.keyframes[i]) for s in seq.submaps for i in sample_indices(len(s.keyframes))]


def candidate_pairs(images: list) -> list[tuple[int, int]]:
    """(later, earlier) index pairs across different submaps; real: every pair of different images."""
    return [(i, j) for i in range(len(images)) for j in range(i)
            if images[i][1] != images[j][1] or images[i][0] == "seq_b"]


def pack(matches: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(matches, np.uint16).tobytes()).decode()


def unpack(text: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), np.uint16).reshape(-1, 2).astype(np.int64)


def record_path(out: Path, source: str, preset: str, adaptive: bool = False) -> Path:
    tag = "real" if source == "real" else Path(source.split(":", 1)[1]).name
    return out / f"pairs-{tag}-{preset}{'-adaptive' if adaptive else ''}.jsonl"


def collect(args) -> int:
    import torch

    from colonslam.features.matching import LightGlueMatcher

    torch.set_num_threads(args.threads)
    config = dataclasses.replace(matcher_config(args.preset, adaptive=args.adaptive), batch_pairs=args.batch)
    matcher = LightGlueMatcher(PRESETS[args.preset].matcher, config, cache_dir=args.cache)
    images = images_of(args.source)
    pairs = candidate_pairs(images)
    path = record_path(Path(args.out), args.source, args.preset, args.adaptive)
    path.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if path.exists():
        done = {(r["i"], r["j"]) for r in map(json.loads, path.read_text().splitlines())}
    print(f"{args.source} / {args.preset}{' adaptive' if args.adaptive else ''}: {len(images)} images, "
          f"{len(pairs)} pairs, {len(done)} already recorded", flush=True)
    start = time.perf_counter()
    feats = matcher.features([kf for _, _, kf in images])
    print(f"features: {time.perf_counter() - start:.0f} s", flush=True)
    by_query: dict[int, list[int]] = {}
    for i, j in pairs:
        by_query.setdefault(i, []).append(j)
    rng = np.random.default_rng(0)
    counts_of = {}
    for i, js in by_query.items():
        for j, c in zip(js, mutual_counts(feats[i].descriptors, [feats[j].descriptors for j in js],
                                          SIMILARITY_FLOORS)):
            counts_of[(i, j)] = c.tolist()
    overlaps = json.loads(Path(args.overlap).read_text()) if args.overlap else {}
    top = np.quantile([c[0] for c in counts_of.values()], 1 - args.top) if counts_of else 0
    reuse = {}
    if args.reuse:  # pairs already matched, read back (a uniform sample): kept in whichever stratum they fall
        reuse = {(r["i"], r["j"]): r for r in map(json.loads, Path(args.reuse).read_text().splitlines())
                 if r.get("lg") is not None}
    plan = []
    for (i, j), c in counts_of.items():
        strong = args.sample >= 1 or overlaps.get(f"{i},{j}", 0.0) > 0 or c[0] >= top
        keep = strong or rng.random() < args.sample or (i, j) in reuse
        plan.append((i, j, c, bool(strong), keep))
    todo = [p for p in plan if p[4] and (p[0], p[1]) not in done]
    todo.sort(key=lambda p: (p[0] * 1_000_003 + p[1]) * 2_654_435_761 % 2**32)  # fixed pseudo-random order
    if args.limit:
        todo = todo[: args.limit]
    print(f"LightGlue on {len(todo)} pairs ({sum(p[3] for p in plan)} of {len(plan)} strong, {len(reuse)} known; "
          f"others sampled at {args.sample})", flush=True)
    with path.open("a") as sink:
        if not done:
            for i, j, counts, strong, keep in plan:
                if not keep:
                    sink.write(json.dumps({"i": i, "j": j, "mutual": counts, "strong": strong, "lg": None}) + "\n")
        for i, j, *_ in [p for p in todo if (p[0], p[1]) in reuse]:
            sink.write(json.dumps({**reuse[(i, j)], "strong": next(p[3] for p in plan if p[:2] == (i, j))}) + "\n")
        todo = [p for p in todo if (p[0], p[1]) not in reuse]
        step = max(1, matcher.config.batch_pairs)
        for n in range(0, len(todo), step):
            chunk = todo[n:n + step]
            t = time.perf_counter()
            found = matcher.match_batch([(feats[i], feats[j]) for i, j, *_ in chunk])
            seconds = (time.perf_counter() - t) / len(chunk)
            for (i, j, counts, strong, _), matches in zip(chunk, found):
                p0, p1 = feats[i].keypoints[matches[:, 0]], feats[j].keypoints[matches[:, 1]]
                inliers = [fundamental_inliers(p0, p1, feats[i].image_size, px) for px in INLIER_PX]
                sink.write(json.dumps({"i": i, "j": j, "a": str(images[i][2].image_path),
                                       "b": str(images[j][2].image_path), "ga": images[i][0], "gb": images[j][0],
                                       "sa": images[i][1], "sb": images[j][1], "mutual": counts, "strong": strong,
                                       "lg": len(matches), "inliers": inliers, "lg_s": round(seconds, 4),
                                       "matches": pack(matches)}) + "\n")
            sink.flush()
            if n // step % 10 == 0:
                print(f"  {n}/{len(todo)} pairs, {time.perf_counter() - start:.0f} s", flush=True)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect")
    c.add_argument("--source", required=True, help="'real' or sim:FOLDER")
    c.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    c.add_argument("--adaptive", action="store_true", help="LightGlue with its early stoppers on")
    c.add_argument("--out", required=True)
    c.add_argument("--cache", default=None, help="feature cache folder (re-usable)")
    c.add_argument("--overlap", default=None, help="JSON 'i,j' -> wall overlap of the two images (simulated): "
                                                    "pairs that share wall are always matched")
    c.add_argument("--top", type=float, default=0.03, help="share of pairs with the most mutual neighbours that "
                                                           "are always matched")
    c.add_argument("--reuse", default=None, help="an earlier record file of the same source and preset")
    c.add_argument("--batch", type=int, default=8, help="LightGlue pairs per call (equal keypoint counts only)")
    c.add_argument("--sample", type=float, default=1.0, help="rate at which pairs below the floor are matched")
    c.add_argument("--limit", type=int, default=0)
    c.add_argument("--threads", type=int, default=2)
    r = sub.add_parser("report")
    r.add_argument("--out", required=True)
    r.add_argument("--overlap", action="append", default=[], metavar="SOURCE=FILE",
                   help="wall overlap of a simulated source's pairs (as for collect)")
    r.add_argument("--th", action="append", default=[], metavar="PRESET=N[,N...]",
                   help=f"th_LG values to report the pre-filter bound at (default {TH_LG})")
    args = parser.parse_args()
    if args.command == "collect":
        return collect(args)
    from bench.trigger_report import report

    overlaps = dict(item.split("=", 1) for item in args.overlap)
    thresholds = {k: [int(x) for x in v.split(",")] for k, v in (item.split("=", 1) for item in args.th)}
    return report(Path(args.out), thresholds or None, overlaps)


if __name__ == "__main__":
    sys.exit(main())
