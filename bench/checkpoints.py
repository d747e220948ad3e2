"""Localization-network checkpoints side by side in the SLAM loop on held-out colons.

    .venv/bin/python bench/checkpoints.py HELDOUT_SEQUENCE... --checkpoint A.pt --checkpoint B.pt \\
        --cache-dir CACHE [--markdown out.md] [--json out.json]

For each checkpoint, each scoring mode it was calibrated for runs the loop at the checkpoint's own
threshold, without and with the topological prior (m = 5): L (``network``), cosine on its
fine-tuned backbone (``retrieval``) and cosine on the untouched pre-trained backbone. Two ceiling
rows (the simulator's ground truth as L, + prior) sit beside them: knowing the place relation, and
knowing only which wall each image saw, the most an image-pair network can score through this
loop; rows far below the second are the model's fault, not the labels'. Mean ± sd (min–max) of
P, R and F0.5 over the colons, and each colon's F0.5.

Descriptors come from the frozen trunk's cached activations (``--cache-dir``, shared with
``colonslam train``) through each checkpoint's tail, exactly as training and calibration compute
them, so comparing checkpoints costs one trunk pass per keyframe instead of a full pass per
checkpoint. ``bench/accuracy.py`` runs the same rows from the images (and the LightGlue rows).
A colon whose simulation seed trained or calibrated a checkpoint is refused.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.evaluation.oracle import CEILING_ROWS, scorer_ceiling
from colonslam.evaluation.tables import figures_text, markdown_table, pooled, spread_text
from colonslam.features.backbones import Backbone, build_backbone
from colonslam.features.cache import ArrayCache
from colonslam.features.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from colonslam.features.network import cosine_similarity
from colonslam.io.model import Sequence
from colonslam.io.sequence import read_sequence
from colonslam.sim.groundtruth import read_simulation_seed
from colonslam.topo.config import SLAMConfig
from colonslam.topo.slam import map_sequence
from colonslam.training.data import trunk_features
from colonslam.training.evaluate import mlp_similarity
from colonslam.training.threshold import PrecomputedScorer

MODES = (("L (network)", "network", "network"), ("retrieval (cosine, fine-tuned)", "retrieval", "retrieval"),
         ("retrieval (cosine, pre-trained)", "retrieval-pretrained", "retrieval"))


def tail_digest(backbone: Backbone) -> str:
    """The tail's weights as a checkpoint stores them (float16): two backbones with one digest give
    the same descriptors up to float16 rounding, and are described once (a head-only checkpoint's
    tail is the pre-trained one)."""
    import hashlib

    h = hashlib.blake2b(digest_size=8)
    h.update(backbone.weights_id.encode())
    for name, tensor in sorted(backbone.tail_state().items()):
        h.update(name.encode() + tensor.half().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


TABLES: dict[tuple[str, str], dict[str, np.ndarray]] = {}


@torch.no_grad()
def descriptor_table(backbone: Backbone, sequence: Sequence, cache: ArrayCache) -> dict[str, np.ndarray]:
    """Image path -> descriptor of every keyframe of ``sequence`` (trunk from the cache)."""
    key = (tail_digest(backbone), str(sequence.root))
    if key not in TABLES:
        TABLES[key] = _describe(backbone, sequence, cache)
    return TABLES[key]


def _describe(backbone: Backbone, sequence: Sequence, cache: ArrayCache) -> dict[str, np.ndarray]:
    keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
    features, masks = trunk_features(backbone, keyframes, cache)
    out = []
    for start in range(0, len(keyframes), 128):
        sel = slice(start, start + 128)
        out.append(backbone.describe_features(features[sel].float(), None if masks is None else masks[sel].float()))
    descriptors = torch.cat(out).numpy()
    return {str(kf.image_path): d for kf, d in zip(keyframes, descriptors)}


def f05(e: Evaluation) -> float:
    """F0.5, and 0 (not undefined) when nothing was right: revisits missed, or submaps localized
    where the colon has no revisit."""
    value = e.f05
    return 0.0 if math.isnan(value) and not (math.isnan(e.recall) and math.isnan(e.precision)) else value


def checkpoint_rows(path: Path, sequences: list[Sequence], cache: ArrayCache, m: int) -> list[dict]:
    network = load_checkpoint(path)
    pretrained = build_backbone(network.backbone.config)
    tables = {"tuned": [descriptor_table(network.backbone, s, cache) for s in sequences],
              "pretrained": [descriptor_table(pretrained, s, cache) for s in sequences]}
    rows = []
    for label, key, loop_mode in MODES:
        if key not in network.thresholds:
            continue
        similarity = mlp_similarity(network.head) if key == "network" else cosine_similarity
        which = "pretrained" if key == "retrieval-pretrained" else "tuned"
        for prior in (False, True):
            config = SLAMConfig(mode=loop_mode, prior=prior, m=m, th_sim=float(network.thresholds[key]))
            evaluations = []
            for sequence, table in zip(sequences, tables[which]):
                scorer = PrecomputedScorer(table, similarity, threshold=config.th_sim)
                evaluations.append(evaluate_nodes(map_sequence(sequence, config, scorer, None).nodes,
                                                  sequence.labels))
            rows.append({"checkpoint": str(path), "method": label + (" + prior" if prior else ""), "mode": key,
                         "prior": prior, "th_sim": config.th_sim, "evaluations": evaluations})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("sequences", nargs="+", help="labelled held-out simulated sequences")
    parser.add_argument("--checkpoint", action="append", help="checkpoint to compare (repeat; default: shipped)")
    parser.add_argument("--cache-dir", required=True, help="trunk activation cache (shared with colonslam train)")
    parser.add_argument("--m", type=int, default=5, help="topological prior: window radius in hops")
    parser.add_argument("--no-ceiling", action="store_true")
    parser.add_argument("--markdown")
    parser.add_argument("--json")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    checkpoints = [Path(c) for c in (args.checkpoint or [str(DEFAULT_CHECKPOINT)])]
    sequences = [read_sequence(p) for p in args.sequences]
    for path in checkpoints:
        info = load_checkpoint(path).info
        used = set(info.get("train_seeds", [])) | set(info.get("val_seeds", []))
        for s in sequences:
            if read_simulation_seed(s.root) in used:
                print(f"error: {s.root}: simulated with seed {read_simulation_seed(s.root)}, which trained or "
                      f"calibrated {path}", file=sys.stderr)
                return 2
    t0 = time.perf_counter()
    cache = ArrayCache("trunk", max_items=100_000, disk_dir=args.cache_dir)
    base = SLAMConfig(mode="network", prior=True, m=args.m)
    rows = [] if args.no_ceiling else [{"checkpoint": "", "method": label,
                                        "evaluations": [scorer_ceiling(s, base, level) for s in sequences]}
                                       for label, level in CEILING_ROWS]
    for path in checkpoints:
        rows.extend(checkpoint_rows(path, sequences, cache, args.m))
    names = ", ".join(s.root.name for s in sequences)
    body = []
    for row in rows:
        ev, total = row["evaluations"], pooled(row["evaluations"])
        th = f"{row['th_sim']:.4f}" if "th_sim" in row else ""
        body.append([Path(row["checkpoint"]).name, row["method"], th, spread_text(e.precision for e in ev),
                     spread_text(e.recall for e in ev), spread_text(f05(e) for e in ev),
                     figures_text(total.precision, total.recall, f05(total)), " ".join(f"{f05(e):.2f}" for e in ev)])
    lines = [(f"{len(sequences)} held-out colons ({names}); loop without LightGlue, m = {args.m}; "
             f"{time.perf_counter() - t0:.0f} s"), "",
             *markdown_table(["checkpoint", "method", "th_sim", "P (mean ± sd, min–max)", "R", "F0.5",
                              "pooled P / R / F0.5", "F0.5 per colon"], body)]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text)
    if args.json:
        payload = [{k: v for k, v in row.items() if k != "evaluations"}
                   | {"per_colon": {s.root.name: e.summary() for s, e in zip(sequences, row["evaluations"])}}
                   for row in rows]
        Path(args.json).write_text(json.dumps(payload, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
