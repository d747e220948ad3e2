"""Held-out evaluation of a checkpoint, as reported in the model card (assets/README.md).

    .venv/bin/python bench/checkpoint_report.py --checkpoint assets/colonslam-L-efficientnet-lite0.pt \\
        --sequences data/test --cache-dir data/cache --json metrics.json

Every scoring mode is scored on the same pairs (``evaluate``): the network (fine-tuned backbone +
MLP), cosine on the fine-tuned backbone, and cosine on the untouched pre-trained backbone (the
untrained ImageNet baseline), each at its own threshold calibrated on the validation sequences.
``--pooling`` instead compares GeM and average pooling for the pre-trained cosine baseline.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.evaluation.tables import markdown_table
from colonslam.features.backbones import build_backbone
from colonslam.features.cache import ArrayCache
from colonslam.features.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from colonslam.features.network import cosine_similarity
from colonslam.training.data import find_sequences, load_training_sequence
from colonslam.training.evaluate import evaluate_modes, metrics, score_split, split_descriptors
from colonslam.training.loop import PairSet, TrainConfig

MODE_NAMES = {"network": "L (fine-tuned backbone + MLP)", "retrieval": "cosine, fine-tuned backbone",
              "retrieval-pretrained": "cosine, pre-trained backbone (untrained baseline)"}


def evaluate_checkpoint(checkpoint: str | Path, sequences: list[Path], cache_dir=None, seed: int = 0) -> dict:
    network = load_checkpoint(checkpoint)
    config = TrainConfig(**{k: v for k, v in network.info.get("config", {}).items()
                            if k in TrainConfig.__dataclass_fields__ and k != "backbone"})
    cache = ArrayCache("trunk", max_items=1_000_000, disk_dir=cache_dir)
    seqs = [load_training_sequence(p, network.backbone, cache) for p in sequences]
    pairs = PairSet.build(seqs, config)
    pretrained = build_backbone(network.backbone.config)
    scores = evaluate_modes(network.head, network.backbone, pretrained, pairs, config, seed)
    calibration = network.info.get("calibration", {})
    out = {"sequences": [str(p) for p in sequences], "keyframes": int(len(pairs.features)), "modes": {}}
    for mode, s in scores.items():
        pair_threshold = calibration.get(mode, {}).get("pair_threshold", 0.5)
        out["modes"][mode] = metrics(s, network.thresholds[mode], pair_threshold, config.calibration_beta)
    return out


def compare_pooling(sequences: list[Path], cache_dir=None, seed: int = 0) -> dict:
    """Cosine AUC of the pre-trained backbone with GeM and with average pooling (same trunk cache)."""
    base = build_backbone()
    cache = ArrayCache("trunk", max_items=1_000_000, disk_dir=cache_dir)
    pairs = PairSet.build([load_training_sequence(p, base, cache) for p in sequences], TrainConfig())
    out = {}
    for pooling in ("gem", "avg"):
        backbone = build_backbone(replace(base.config, pooling=pooling))
        s = score_split(pairs.sequences, split_descriptors(backbone, pairs), cosine_similarity, seed=seed)
        m = metrics(s, 0.5, 0.5)
        out[pooling] = {"keyframe_auc": m["keyframe_auc"], "submap_auc": m["submap_auc"]}
    return out


def markdown(result: dict) -> str:
    header = ["scoring mode", "keyframe-pair AUC", "keyframe-pair accuracy", "submap-pair AUC", "loop P", "loop R",
              "loop F0.5", "threshold"]
    keys = ("keyframe_auc", "keyframe_accuracy", "submap_auc", "loop_precision", "loop_recall", "loop_f05", "threshold")
    return "\n".join(markdown_table(header, ([MODE_NAMES.get(mode, mode), *(f"{m[k]:.3f}" for k in keys)]
                                             for mode, m in result["modes"].items())))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="held-out metrics of a localization-network checkpoint")
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    parser.add_argument("--sequences", nargs="+", required=True, help="labelled held-out sequences")
    parser.add_argument("--cache-dir", help="trunk activation cache (shared with colonslam train)")
    parser.add_argument("--json", help="also write the metrics here")
    parser.add_argument("--pooling", action="store_true", help="compare GeM and average pooling instead")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    sequences = find_sequences(args.sequences)
    if args.pooling:
        result = compare_pooling(sequences, args.cache_dir)
        print(json.dumps(result, indent=2))
    else:
        result = evaluate_checkpoint(args.checkpoint, sequences, args.cache_dir)
        print(f"{len(sequences)} sequences, {result['keyframes']} keyframes")
        print(markdown(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
