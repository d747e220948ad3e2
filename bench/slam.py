"""Benchmark of the ColonSLAM loop on the simulator's ``paper`` profile (seeds 100-104).

Prints, on this machine:
1. per-keyframe extraction cost (global descriptor, local features);
2. per sequence: the full method cold (fresh models, every extraction paid: the online figure,
   against the target of a 120-submap sequence in under 2 minutes on 2 cores), then each mode
   with warm caches: total, per-submap latency median / p95, mean window size;
3. the caches-off baseline on a prefix: every map keyframe re-described for every submap and
   every LightGlue pair re-extracted, as a naive loop would; ratio to the cached loop;
4. scaling: the loop over 50 / 100 / 200 / 400 submaps (the paper sequences concatenated), with
   and without the prior.

    .venv/bin/python bench/slam.py                      # simulates runs/bench-paper if missing
    .venv/bin/python bench/slam.py --sequences DIR ...  # any labelled sequences
    .venv/bin/python bench/slam.py --quick              # one sequence, small prefix, no scaling
    .venv/bin/python bench/slam.py --quick --max-submaps 40   # ... and only its first 40 submaps
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.evaluation.metrics import evaluate_nodes  # noqa: E402
from colonslam.evaluation.tables import machine_description  # noqa: E402
from colonslam.features.cache import ArrayCache  # noqa: E402
from colonslam.io.model import Sequence, Submap  # noqa: E402
from colonslam.io.sequence import read_sequence  # noqa: E402
from colonslam.topo.config import SLAMConfig  # noqa: E402
from colonslam.topo.models import Models  # noqa: E402
from colonslam.topo.scoring import sample_indices  # noqa: E402
from colonslam.topo.slam import ColonSLAM  # noqa: E402

MODES = [("full", True), ("network", True), ("network", False), ("retrieval", True), ("lightglue", True)]


def simulate_paper(folder: Path) -> list[Path]:
    if not folder.is_dir() or not any(folder.iterdir()):
        print(f"simulating the paper profile into {folder} (seeds from 100) ...", flush=True)
        subprocess.run([str(REPO / ".venv/bin/colonslam"), "simulate", "--profile", "paper", "--seed", "100",
                        "--out", str(folder)], check=True)
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))


def stats(latencies: list[float]) -> str:
    a = np.asarray(latencies)
    return f"median {np.median(a):7.0f} ms  p95 {np.percentile(a, 95):7.0f} ms"


def run(sequence_or_submaps, config: SLAMConfig, scorer, matcher, slam_cls=ColonSLAM, **kw):
    submaps = sequence_or_submaps.submaps if isinstance(sequence_or_submaps, Sequence) else sequence_or_submaps
    slam = slam_cls(config, scorer, matcher, **kw)
    start = time.perf_counter()
    latencies = [slam.process(s).elapsed_ms for s in submaps]
    windows = [len(d.window) for d in slam.map.decisions[1:]] or [0]
    return slam.map, latencies, time.perf_counter() - start, float(np.mean(windows))


class NaiveSLAM(ColonSLAM):
    """The caches-off baseline: re-describes every window submap's keyframes for every submap."""

    def __init__(self, config, scorer, matcher, submaps: dict[int, Submap]):
        super().__init__(config, scorer, matcher)
        self.submaps = submaps

    def search(self, submap_id, keyframes, descriptors, window):
        if self.scorer is not None:
            for node in window.nodes:
                for s in self.map.nodes[node]:
                    self.scorer.describe(self.submaps[s].keyframes)
        return super().search(submap_id, keyframes, descriptors, window)


def uncached_models(config: SLAMConfig):
    """Scorer and matcher with every per-image and per-pair cache disabled."""
    from colonslam.features.matching import MatcherConfig, load_matcher

    models = Models(config)
    scorer = models.scorer(config.scorer_mode) if config.scorer_mode else None
    if scorer is not None:
        scorer.extractor.cache = ArrayCache("descriptors", max_items=0)
    matcher = None
    if config.uses_lightglue:
        matcher = load_matcher(config.matcher, dataclasses.replace(MatcherConfig(), cache_items=0))
    return scorer, matcher


def extraction_costs(sequence: Sequence, config: SLAMConfig, n: int = 24) -> dict:
    models = Models(config)
    keyframes = [kf for s in sequence.submaps for kf in s.keyframes][:n]
    scorer = models.scorer("network")
    start = time.perf_counter()
    scorer.describe(keyframes)
    out = {"descriptor_ms": (time.perf_counter() - start) * 1000 / len(keyframes)}
    matcher = models.matcher()
    start = time.perf_counter()
    matcher.features(keyframes[:12])
    out["local_features_ms"] = (time.perf_counter() - start) * 1000 / 12
    pairs = [(keyframes[i], keyframes[j]) for i, j in ((0, 1), (0, 6), (2, 9), (3, 11), (5, 10), (1, 7))]
    start = time.perf_counter()
    counts = [matcher.count_matches(a, b) for a, b in pairs]
    out["lightglue_ms_per_pair"] = (time.perf_counter() - start) * 1000 / len(pairs)
    out["example_counts"] = counts
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="+", help="labelled sequences (default: the paper profile)")
    parser.add_argument("--sim-dir", default=str(REPO / "runs" / "bench-paper"))
    parser.add_argument("--matcher", default=None, help="override the matcher (e.g. xfeat+lighterglue)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="SLAM config override")
    parser.add_argument("--baseline-submaps", type=int, default=30, help="prefix length for the caches-off run")
    parser.add_argument("--scaling", default="50,100,200,400")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--max-submaps", type=int, default=None,
                        help="use only the first N submaps of each sequence (a cheaper run; says so in the JSON)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", default=str(REPO / "runs" / "bench-slam.json"))
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    from colonslam.config import load_config

    base = load_config(SLAMConfig(), sets=args.set, table="slam")
    if args.matcher:
        base = dataclasses.replace(base, matcher=args.matcher)
    paths = [Path(p) for p in args.sequences] if args.sequences else simulate_paper(Path(args.sim_dir))
    sequences = [read_sequence(p) for p in paths]
    if args.quick:
        sequences = sequences[:1]
    if args.max_submaps:
        for sequence in sequences:
            if len(sequence) > args.max_submaps:
                sequence.submaps = sequence.submaps[: args.max_submaps]
                sequence.name = f"{sequence.name}[:{args.max_submaps}]"
    report: dict = {"machine": machine_description(), "config": dataclasses.asdict(base), "sequences": {}}
    print(f"machine: {report['machine']}; matcher {base.matcher}")

    costs = extraction_costs(sequences[0], base)
    report["extraction"] = costs
    print(f"extraction: descriptor {costs['descriptor_ms']:.0f} ms/keyframe, local features "
          f"{costs['local_features_ms']:.0f} ms/image, LightGlue {costs['lightglue_ms_per_pair']:.0f} ms/pair")

    print("\n== per sequence: full method cold (fresh models), then each mode with warm caches")
    for sequence in sequences:
        entry = report["sequences"].setdefault(sequence.name, {"submaps": len(sequence),
                                                               "keyframes": sequence.num_keyframes})
        models = Models(base)
        full = dataclasses.replace(base, mode="full", prior=True)
        scorer, matcher = models.for_config(full)
        tmap, lat, total, window = run(sequence, full, scorer, matcher)
        ev = evaluate_nodes(tmap.nodes, sequence.labels) if sequence.labels else None
        entry["full_cold"] = {"total_s": total, "median_ms": float(np.median(lat)),
                              "p95_ms": float(np.percentile(lat, 95)), "window": window}
        print(f"{sequence.name:>14} {len(sequence):4d} submaps  full COLD   {total:7.1f} s  {stats(lat)}  "
              f"window {window:4.1f}" + (f"  P {ev.precision:.2f} R {ev.recall:.2f}" if ev else ""), flush=True)
        for mode, prior in MODES:
            config = dataclasses.replace(base, mode=mode, prior=prior)
            scorer, matcher = models.for_config(config)
            keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
            if scorer is not None:
                scorer.describe(keyframes)
            tmap, lat, total, window = run(sequence, config, scorer, matcher)
            entry[config.label()] = {"total_s": total, "median_ms": float(np.median(lat)),
                                     "p95_ms": float(np.percentile(lat, 95)), "window": window}
            print(f"{'':>14} {'':>12}  {config.label():<16} {total:7.1f} s  {stats(lat)}  window {window:4.1f}",
                  flush=True)

    print(f"\n== caches-off baseline (first {args.baseline_submaps} submaps of {sequences[0].name}, full mode)")
    prefix = sequences[0].submaps[: args.baseline_submaps]
    full = dataclasses.replace(base, mode="full", prior=True)
    scorer, matcher = Models(base).for_config(full)
    _, lat_c, cached, _ = run(prefix, full, scorer, matcher)
    scorer_u, matcher_u = uncached_models(full)
    _, lat_u, naive, _ = run(prefix, full, scorer_u, matcher_u, slam_cls=NaiveSLAM,
                             submaps={s.id: s for s in prefix})
    report["baseline"] = {"submaps": len(prefix), "cached_s": cached, "uncached_s": naive, "ratio": naive / cached}
    print(f"cached (cold start) {cached:7.1f} s   caches off {naive:7.1f} s   ratio {naive / cached:5.1f}x")

    if not args.quick:
        print("\n== scaling: the loop over concatenated paper sequences (warm descriptors)")
        pool = [s for seq in sequences for s in seq.submaps]
        models = Models(base)
        report["scaling"] = {}
        for n in [int(x) for x in args.scaling.split(",")]:
            if n > len(pool):
                print(f"{n:5d} submaps: only {len(pool)} available, skipped")
                continue
            submaps = [Submap(i, s.name, s.keyframes, path=s.path) for i, s in enumerate(pool[:n])]
            row = {}
            for mode, prior in (("network", True), ("network", False), ("full", True)):
                config = dataclasses.replace(base, mode=mode, prior=prior)
                scorer, matcher = models.for_config(config)
                scorer.describe([kf for s in submaps for kf in s.keyframes])
                if matcher is not None:
                    matcher.features([s.keyframes[i] for s in submaps
                                      for i in sample_indices(len(s.keyframes), config.lg_images)])
                _, lat, total, window = run(submaps, config, scorer, matcher)
                row[config.label()] = {"total_s": total, "median_ms": float(np.median(lat)),
                                       "p95_ms": float(np.percentile(lat, 95)), "window": window}
            report["scaling"][n] = row
            print(f"{n:5d} submaps  " + "   ".join(
                f"{k}: {v['total_s']:6.1f} s ({v['median_ms']:5.0f} ms/submap, window {v['window']:5.1f})"
                for k, v in row.items()), flush=True)

    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    print(f"\nfigures written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
