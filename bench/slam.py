"""Benchmark of the ColonSLAM loop: per-submap latency, caches, scaling, and the public code's cost.

Prints, in one run on this machine (device, load and settings in the header; every latency both
as wall clock and as this process's CPU time, which with one torch thread is close to what an
idle core would take, so figures from a loaded machine stay comparable):
1. per sequence, ``colonslam run`` with the defaults **cold**: fresh models and an empty feature
   cache, so every descriptor and local feature is extracted inside the submap that first needs
   it; per-submap latency median / p95 against the real-time target (the video time one submap
   covers, about 5 s);
2. the same models again **warm** (every per-image result cached) for each mode: total,
   per-submap median / p95, mean window size; when the defaults cap the pairs screened per
   submap (``lg_max_screened``), full + prior once more without the cap, with the time ratio and
   the share of identical decisions;
3. the **public code's cost profile** on a prefix of the first sequence: global descriptors of
   every window keyframe recomputed for every submap, local features re-extracted for every
   LightGlue pair, every candidate pair matched (no pre-filter, no early stop), nothing cached;
   its decisions are compared with the default loop's, and the ratio of their times is printed;
4. **scaling**: the loop (warm) over 50 / 100 / 200 / 400 submaps of the sequences concatenated,
   with and without the prior (with it, time per submap must stay flat: linear growth).

    python bench/slam.py --sequences SEQ [SEQ ...]          # any sequences (labelled ones are scored)
    python bench/slam.py --sequences SEQ --quick            # cold + warm full only, short baseline
    python bench/slam.py --sequences SEQ --parts baseline   # only the public-code cost ratio
    python bench/slam.py --sequences SEQ [SEQ ...] --parts cold   # only the cold run of the defaults
    python bench/slam.py ... --set profile=paper            # any SLAM option, as for colonslam run
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as colonslam sets it, before torch loads OpenMP

from colonslam.config import load_config
from colonslam.evaluation.diagnosis import placed_with
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.evaluation.tables import machine_description
from colonslam.io.model import Keyframe, Submap
from colonslam.io.sequence import read_sequence
from colonslam.topo.config import SLAMConfig
from colonslam.topo.models import Models
from colonslam.topo.rules import trigger_a
from colonslam.topo.scoring import sample_indices
from colonslam.topo.slam import ColonSLAM

MODES = [("full", True), ("network", True), ("network", False), ("retrieval", True), ("lightglue", True),
         ("lightglue", False)]


def load() -> str:
    return "load average " + " / ".join(f"{x:.1f}" for x in os.getloadavg())


def summary(latencies: list[float], total: float, windows: list[int], cpu_ms: list[float]) -> dict:
    """Wall-clock latencies, and the CPU time of this process per submap: with one torch thread
    that is close to what the submap would take on an idle core, whatever else the machine runs."""
    a, c = np.asarray(latencies), np.asarray(cpu_ms)
    return {"total_s": total, "median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)),
            "max_ms": float(a.max()), "cpu_median_ms": float(np.median(c)), "cpu_p95_ms": float(np.percentile(c, 95)),
            "cpu_total_s": float(c.sum() / 1000), "window": float(np.mean(windows or [0])), "load": os.getloadavg()[0]}


def line(label: str, s: dict) -> str:
    return (f"  {label:<18} {s['total_s']:8.1f} s   median {s['median_ms']:7.0f} ms   p95 {s['p95_ms']:7.0f} ms   "
            f"CPU time median {s['cpu_median_ms']:6.0f} ms p95 {s['cpu_p95_ms']:6.0f} ms   "
            f"window {s['window']:5.1f}   (load {s['load']:.1f})")


def timed(run_submaps: list[Submap], config: SLAMConfig, scorer, matcher, slam_cls=ColonSLAM, **kw):
    slam = slam_cls(config, scorer, matcher, **kw)
    start = time.perf_counter()
    latencies, cpu_ms = [], []
    for s in run_submaps:
        cpu = time.process_time()
        latencies.append(slam.process(s).elapsed_ms)
        cpu_ms.append(1000 * (time.process_time() - cpu))
    total = time.perf_counter() - start
    return slam.map, summary(latencies, total, [len(d.window) for d in slam.map.decisions[1:]], cpu_ms)


def decisions(tmap) -> list[tuple]:
    return [(d.node, d.new_node, d.trigger) for d in tmap.decisions]


class PublicCost(ColonSLAM):
    """The same decisions at the public code's cost: nothing cached, every candidate pair matched.

    Every submap re-describes the keyframes of its whole window (no descriptor store), and every
    LightGlue pair extracts both images' features again; all pairs of all candidate nodes are
    matched before the first success is taken, so the decision is the one trigger a gives.
    """

    def __init__(self, config, scorer, matcher, submaps: dict[int, Submap]):
        super().__init__(config, scorer, matcher)
        self.submaps = submaps

    def search(self, submap_id, keyframes, descriptors, window):
        if self.scorer is not None:
            for node in window.nodes:
                for s in self.map.nodes[node]:
                    self.scorer.extractor.describe_images([kf.load_image() for kf in self.submaps[s].keyframes])
        return super().search(submap_id, keyframes, descriptors, window)

    def lightglue(self, keyframes, nodes, sim=None, columns=None):
        query_idx = sample_indices(len(keyframes), self.config.lg_images)
        pairs = [(node, q, s, j) for node in nodes for q in query_idx for s in self.map.nodes[node]
                 for j in self._sampled[s]]
        counts = [self._fresh_count(keyframes[q], self._keyframes[s][j]) for _, q, s, j in pairs]
        found = trigger_a([(c, None) for c in counts], lambda c, _: c, self.th_lg)
        return None if found is None else (pairs[found[0]][0], found[1])

    def _fresh_count(self, a: Keyframe, b: Keyframe) -> int:
        fa, fb = self.matcher.extractor.extract([a.load_image(), b.load_image()])
        return len(self.matcher.match_features(fa, fb))


def cold_models(config: SLAMConfig, folder: str) -> Models:
    return Models(dataclasses.replace(config, cache_dir=folder))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="+", required=True, help="sequence folders (labelled ones are scored)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="SLAM config override")
    parser.add_argument("--baseline-submaps", type=int, default=20, help="prefix for the public-cost baseline")
    parser.add_argument("--scaling", default="50,100,200,400")
    parser.add_argument("--quick", action="store_true", help="full mode only, no scaling")
    parser.add_argument("--parts", default="sequences,baseline,scaling",
                        help="which parts to run (comma-separated: sequences, baseline, scaling)")
    parser.add_argument("--max-submaps", type=int, default=None, help="only the first N submaps of each sequence")
    parser.add_argument("--threads", type=int, default=None, help="CPU threads, as colonslam --threads (default: colonslam's own)")
    parser.add_argument("--json", default=str(REPO / "runs" / "bench-slam.json"))
    args = parser.parse_args()

    from colonslam.threads import configure_threads

    threads = configure_threads(args.threads)  # with the product's passive OpenMP waits
    base = load_config(SLAMConfig(), None, args.set, table="slam")
    sequences = [read_sequence(p) for p in args.sequences]
    for sequence in sequences:
        if args.max_submaps and len(sequence) > args.max_submaps:
            sequence.submaps = sequence.submaps[: args.max_submaps]
            sequence.name = f"{sequence.name}[:{args.max_submaps}]"
    probe = Models(base)
    report: dict = {"machine": machine_description(), "load_at_start": os.getloadavg(),
                    "settings": probe.describe(dataclasses.replace(base, mode="full")),
                    "matcher_settings": probe.settings.to_dict(), "config": dataclasses.asdict(base), "sequences": {}}
    print(f"machine: {report['machine']}; {load()}; {threads} CPU workers (torch at one thread per call)\n{report['settings']}", flush=True)
    parts = set(args.parts.split(","))
    if "cold" in parts:  # the cold run alone: the real-time figure
        parts.add("sequences")
    modes = [] if "cold" in parts else [("full", True)] if args.quick else MODES
    work = tempfile.TemporaryDirectory(prefix="bench-slam-")
    if "sequences" in parts:
        print("\n== per sequence: defaults cold (every extraction inside the submap), then each mode warm")
    for k, sequence in enumerate(sequences if "sequences" in parts else []):
        entry = report["sequences"].setdefault(sequence.name, {"submaps": len(sequence),
                                                               "keyframes": sequence.num_keyframes})
        full = dataclasses.replace(base, mode="full", prior=True)
        models = cold_models(full, os.path.join(work.name, f"cache{k}"))
        scorer, matcher = models.for_config(full)
        tmap, cold = timed(sequence.submaps, full, scorer, matcher)
        entry["full+prior cold"] = cold
        entry["full_decisions"] = decisions(tmap)
        ev = evaluate_nodes(tmap.nodes, sequence.labels) if sequence.labels else None
        score = f"   P {ev.precision:.2f} R {ev.recall:.2f}" if ev else ""
        print(f"{sequence.name}: {len(sequence)} submaps, {sequence.num_keyframes} keyframes{score}")
        print(line("full+prior COLD", cold), flush=True)
        for mode, prior in modes:
            config = dataclasses.replace(base, mode=mode, prior=prior)
            scorer, matcher = models.for_config(config)
            _, warm = timed(sequence.submaps, config, scorer, matcher)
            entry[f"{config.label()} warm"] = warm
            print(line(f"{config.label()} warm", warm), flush=True)
        capped = tmap.config.get("lg_max_screened_used")
        if capped and "cold" not in parts:
            uncapped = dataclasses.replace(full, lg_max_screened=0)
            free_map, free = timed(sequence.submaps, uncapped, *models.for_config(uncapped))
            same = sum(a == b for a, b in zip(placed_with(tmap.decisions), placed_with(free_map.decisions)))
            ev_free = evaluate_nodes(free_map.nodes, sequence.labels) if sequence.labels else None
            entry["full+prior warm, all pairs screened"] = {**free, "identical_decisions": same, "cap": capped}
            print(line("  all pairs screened", free))
            print(f"  screening the {capped} most similar pairs: {free['total_s'] / entry['full+prior warm']['total_s']:.1f}x "
                  f"faster warm, {same}/{len(sequence)} identical decisions"
                  + (f", without the cap P {ev_free.precision:.2f} R {ev_free.recall:.2f}" if ev_free else ""), flush=True)

    first = sequences[0]
    prefix = first.submaps[: args.baseline_submaps] if "baseline" in parts else []
    if prefix:
        print(f"\n== the public code's cost profile: first {len(prefix)} submaps of {first.name}, full + prior")
        full = dataclasses.replace(base, mode="full", prior=True)
        scorer, matcher = cold_models(full, os.path.join(work.name, "baseline-ours")).for_config(full)
        ours_map, ours = timed(prefix, full, scorer, matcher)
        public_models = Models(dataclasses.replace(full, cache_dir=None, prefilter=False))
        scorer, matcher = public_models.for_config(full)
        public_map, public = timed(prefix, full, scorer, matcher, slam_cls=PublicCost,
                                   submaps={s.id: s for s in prefix})
        same = decisions(ours_map) == decisions(public_map)
        ratio = public["total_s"] / ours["total_s"]
        report["public_cost"] = {"submaps": len(prefix), "ours": ours, "public": public, "ratio": ratio,
                                 "decisions_identical": same,
                                 "differing": [i for i, (a, b) in enumerate(zip(decisions(ours_map), decisions(public_map)))
                                               if a != b]}
        print(line("defaults (cold)", ours))
        print(line("public cost", public))
        print(f"  ratio {ratio:.1f}x   decisions identical: {same}", flush=True)

    if not args.quick and "scaling" in parts:
        print("\n== scaling: the loop (warm) over the sequences' submaps concatenated")
        pool = [s for seq in sequences for s in seq.submaps]
        models = Models(base)
        report["scaling"] = {}
        for n in [int(x) for x in args.scaling.split(",")]:
            if n > len(pool):
                print(f"  {n:4d} submaps: only {len(pool)} available, skipped")
                continue
            submaps = [Submap(i, s.name, s.keyframes, path=s.path) for i, s in enumerate(pool[:n])]
            row = {}
            for mode, prior in (("network", True), ("network", False), ("full", True)):
                config = dataclasses.replace(base, mode=mode, prior=prior)
                scorer, matcher = models.for_config(config)
                scorer.describe([kf for s in submaps for kf in s.keyframes])  # warm: extraction not timed
                if matcher is not None:
                    matcher.features([s.keyframes[i] for s in submaps
                                      for i in sample_indices(len(s.keyframes), config.lg_images)])
                _, row[config.label()] = timed(submaps, config, scorer, matcher)
            report["scaling"][n] = row
            print(f"  {n:4d} submaps  " + "   ".join(
                f"{k}: {v['total_s']:6.1f} s ({1000 * v['total_s'] / n:5.0f} ms/submap)" for k, v in row.items()),
                flush=True)

    report["load_at_end"] = os.getloadavg()
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    print(f"\n{load()}; figures written to {args.json}")
    work.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
