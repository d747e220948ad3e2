"""Local features + LightGlue cost: extraction ms/image, matching ms/pair, cached second run.

For each matcher and keypoint budget, on simulated frames (the simulator's ``tiny`` profile) and
on the real Endomapper keyframes (from COLONSLAM_SHARED, skipped when absent):
  extraction   ms per image, one image per call (min / median), cold cache;
  matching     ms per LightGlue pair (min / median) and the median match count;
  second run   a new matcher on the same disk cache: time of features() for the same images as a
               ratio to the first run's extraction, and how many images it extracted (0 expected).
A second table shows what masking does to matches between different places (median count, and
how many such pairs pass th_LG) and to matches between consecutive keyframes.

    .venv/bin/python bench/matching.py [--threads 2] [--images 6] [--pairs 5] [--keypoints 512 1024]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from colonslam.features.device import describe_device, resolve_device
from colonslam.features.local import ExtractorConfig
from colonslam.features.matching import MATCHERS, LightGlueMatcher, MatcherConfig, build_lightglue
from colonslam.features.specs import TH_LG
from colonslam.io import read_sequence
from colonslam.io.model import Keyframe

REPO = Path(__file__).resolve().parents[1]
REAL = Path(os.environ.get("COLONSLAM_SHARED", REPO.parent / "shared")) / "data" / "endomapper_keyframes"
SIM_SEED = 100  # benchmarks use seeds 100-199


def real_frames() -> tuple[list[list[Keyframe]], list[list[Keyframe]]] | None:
    """Per-submap keyframe lists of two explorations (seq_a: 093-095, seq_b: 118)."""
    if not REAL.is_dir():
        return None
    a, b = read_sequence(REAL / "seq_a"), read_sequence(REAL / "seq_b")
    return [s.keyframes for s in a.submaps], [s.keyframes for s in b.submaps]


def simulated_frames(workdir: Path) -> tuple[list[list[Keyframe]], dict[int, set[int]]] | None:
    """Per-submap keyframes of a simulated sequence and its covisibility labels."""
    try:
        from colonslam.sim.sequences import simulate_profile
    except ImportError:
        return None
    out = workdir / "sim"
    simulate_profile(out, "tiny", seed=SIM_SEED)
    seq = read_sequence(out)
    positives = {s.id: seq.labels.positives(s.id) if seq.labels else set() for s in seq.submaps}
    return [s.keyframes for s in seq.submaps], positives


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) * 1000


def consecutive_pairs(submaps: list[list[Keyframe]], n: int) -> list[tuple[Keyframe, Keyframe]]:
    pairs = [(kfs[i], kfs[i + 1]) for kfs in submaps for i in range(len(kfs) - 1)]
    step = max(1, len(pairs) // n)
    return pairs[::step][:n]


def spread(frames: list[Keyframe], n: int) -> list[Keyframe]:
    step = max(1, len(frames) // n)
    return frames[::step][:n]


def cost_row(name: str, keypoints: int, source: str, images: list[Keyframe],
             pairs: list[tuple[Keyframe, Keyframe]], resize: int | None) -> str:
    config = MatcherConfig(extractor=ExtractorConfig(max_keypoints=keypoints, resize=resize, batch_size=1))
    with tempfile.TemporaryDirectory() as cache:
        first = LightGlueMatcher(name, config, cache_dir=cache)
        first.extractor.extract([images[0].load_image()])  # warm-up, not timed
        per_image = [timed(lambda kf=kf: first.features([kf])) for kf in images]
        feats = first.features(images)
        for a, b in pairs:
            first.features([a, b])
        first.match_features(*first.features(list(pairs[0])))  # warm-up
        counts, per_pair = [], []
        for a, b in pairs:
            fa, fb = first.features([a, b])
            per_pair.append(timed(lambda: counts.append(len(first.match_features(fa, fb)))))
        second = LightGlueMatcher(name, config, cache_dir=cache)
        again = timed(lambda: second.features(images))
    n_kp = int(np.median([len(f) for f in feats]))
    ratio = again / sum(per_image)
    return (f"| {name} | {keypoints} | {source} | {n_kp} | {min(per_image):.0f} / {statistics.median(per_image):.0f} "
            f"| {min(per_pair):.0f} / {statistics.median(per_pair):.0f} | {int(np.median(counts))} "
            f"| {ratio:.3f} ({second.extractions} extracted) |")


def attention_row(name: str, source: str, pairs: list[tuple[Keyframe, Keyframe]], resize: int | None) -> str:
    """LightGlue with kornia's cross-attention against the fused one, alternating, on the same pairs."""
    matcher = LightGlueMatcher(name, MatcherConfig(extractor=ExtractorConfig(resize=resize)))
    plain = build_lightglue(matcher.spec, matcher.config, fused_attention=False).to(matcher.device)
    fused = matcher.model
    feats = [matcher.features([a, b]) for a, b in pairs]
    times: dict[str, list[float]] = {"kornia": [], "fused": []}
    counts: dict[str, list[int]] = {"kornia": [], "fused": []}
    matcher.match_features(*feats[0])  # warm-up
    for fa, fb in feats:
        for label, model in (("kornia", plain), ("fused", fused)):
            matcher.model = model
            times[label].append(timed(lambda: counts[label].append(len(matcher.match_features(fa, fb)))))
    matcher.model = fused
    ratio = statistics.median(k / f for k, f in zip(times["kornia"], times["fused"]))
    same = sum(a == b for a, b in zip(counts["kornia"], counts["fused"]))
    return (f"| {name} | {source} | {len(feats[0][0])} | {min(times['kornia']):.0f} / {min(times['fused']):.0f} "
            f"| {ratio:.2f} | {same} / {len(feats)} |")


def mask_rows(name: str, source: str, same: list[tuple[Keyframe, Keyframe]],
              different: list[tuple[Keyframe, Keyframe]], resize: int | None, threshold: int) -> list[str]:
    rows = []
    for masking in (False, True):
        config = MatcherConfig(extractor=ExtractorConfig(masking=masking, resize=resize))
        matcher = LightGlueMatcher(name, config)
        s = [matcher.count_matches(a, b) for a, b in same]
        d = [matcher.count_matches(a, b) for a, b in different]
        rows.append(f"| {name} | {source} | {'on' if masking else 'off'} | {int(np.median(s))} (min {min(s)}) "
                    f"| {int(np.median(d))} (max {max(d)}) | {sum(c > threshold for c in d)} / {len(d)} |")
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--images", type=int, default=6)
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--keypoints", type=int, nargs="+", default=[512, 1024])
    parser.add_argument("--resize", type=int, default=ExtractorConfig().resize, help="long side (default: config)")
    parser.add_argument("--matchers", nargs="+", default=list(MATCHERS))
    parser.add_argument("--no-mask-table", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = describe_device(resolve_device("auto"))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch threads "
          f"{torch.get_num_threads()}, device {device}, torch {torch.__version__}; resize long side {args.resize}")

    with tempfile.TemporaryDirectory() as work:
        sources: dict[str, tuple[list[Keyframe], list, list]] = {}
        sim = simulated_frames(Path(work))
        if sim is None:
            print("simulated frames: colonslam.sim not available, skipped")
        else:
            submaps, positives = sim
            firsts = [kfs[0] for kfs in submaps]
            different = [(firsts[i], firsts[j]) for i in range(len(firsts)) for j in range(i + 1, len(firsts))
                         if j not in positives.get(i, set())]
            sources["simulated"] = (spread([kf for kfs in submaps for kf in kfs], args.images),
                                    consecutive_pairs(submaps, args.pairs), different[: 3 * args.pairs])
        real = real_frames()
        if real is None:
            print(f"real frames: {REAL} not found, skipped")
        else:
            a, b = real
            all_a = [kf for kfs in a for kf in kfs]
            different = [(x, y) for x in spread(all_a, 3) for y in spread(b[0], max(1, args.pairs))][: 3 * args.pairs]
            sources["real"] = (spread(all_a + b[0], args.images), consecutive_pairs(a + b, args.pairs), different)

        print("\n| matcher | max kp | frames | kp/image (median) | extraction ms/image (min / median) "
              "| matching ms/pair (min / median) | matches (median) | cached second run / first |")
        print("|---|---|---|---|---|---|---|---|")
        for name in args.matchers:
            for keypoints in args.keypoints:
                for source, (images, pairs, _) in sources.items():
                    print(cost_row(name, keypoints, source, images, pairs, args.resize), flush=True)

        print("\n| matcher (defaults) | frames | keypoints | LightGlue ms/pair min: kornia / fused cross-attention "
              "| speed-up (median of pairs) | identical counts |")
        print("|---|---|---|---|---|---|")
        for name in args.matchers:
            for source, (_, pairs, _) in sources.items():
                print(attention_row(name, source, pairs, args.resize), flush=True)

        if not args.no_mask_table:
            threshold = TH_LG  # both matchers: the paper's
            print(f"\n| matcher (defaults) | frames | masking | consecutive keyframes: matches | different places: "
                  f"matches | different places > th_LG={threshold} |")
            print("|---|---|---|---|---|---|")
            for name in args.matchers:
                for source, (_, pairs, different) in sources.items():
                    for row in mask_rows(name, source, pairs, different, args.resize, threshold):
                        print(row, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
