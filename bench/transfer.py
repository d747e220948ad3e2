"""Does a checkpoint transfer to real frames? Within-submap vs cross-exploration AUC per scoring mode.

    .venv/bin/python bench/transfer.py --checkpoint L.pt EXPLORATION_A EXPLORATION_B [...]

Each argument is one exploration (a sequence folder of submaps, labels not needed). Keyframes of
one submap were tracked together and show the same wall; keyframes of different explorations are
taken as different places (see ``selfsup``). The three modes are those the loop can run: L
(fine-tuned backbone + MLP), cosine on the fine-tuned backbone, cosine on the untouched pre-trained
backbone. Real colonoscopy keyframes are where a model trained on simulated colons must prove it
generalises, so every checkpoint considered for shipping is scored this way.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.features.backbones import build_backbone
from colonslam.features.cache import ArrayCache
from colonslam.features.checkpoint import DEFAULT_CHECKPOINT, PlaceNetwork, load_checkpoint
from colonslam.features.network import cosine_similarity
from colonslam.training.data import from_sequence
from colonslam.training.evaluate import mlp_similarity
from colonslam.training.loop import PairSet, describe
from colonslam.training.selfsup import merge, within_vs_cross_auc


def transfer_auc(network: PlaceNetwork, explorations: list[Path], cache_dir=None) -> dict:
    """{mode: {"auc", "within_pairs", "cross_pairs"}} on the explorations' keyframes."""
    from colonslam.io.sequence import read_sequence

    cache = ArrayCache("trunk", max_items=1_000_000, disk_dir=cache_dir)
    sequences = [from_sequence(read_sequence(p), network.backbone, cache) for p in explorations]
    merged, structure = merge(sequences)
    pairs = PairSet(sequences=[merged], features=merged.features, masks=merged.masks,
                    offsets=np.array([0, len(merged)]), pair_masks=[], queries=np.zeros(0, np.int64))
    pretrained = build_backbone(network.backbone.config)
    tuned, base = describe(network.backbone, pairs).cpu().numpy(), describe(pretrained, pairs).cpu().numpy()
    return {"network": within_vs_cross_auc(mlp_similarity(network.head), tuned, structure),
            "retrieval": within_vs_cross_auc(cosine_similarity, tuned, structure),
            "retrieval-pretrained": within_vs_cross_auc(cosine_similarity, base, structure)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="within-submap vs cross-exploration AUC of a checkpoint")
    parser.add_argument("explorations", nargs="+", help="one sequence folder per exploration (two or more)")
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    parser.add_argument("--cache-dir", help="trunk activation cache (shared with colonslam train)")
    parser.add_argument("--json", help="also write the result here")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    from colonslam.errors import ColonSLAMError

    try:
        if len(args.explorations) < 2:
            raise ColonSLAMError(None, "give two or more explorations (cross-exploration pairs are the negatives)")
        result = transfer_auc(load_checkpoint(args.checkpoint), [Path(p) for p in args.explorations],
                              args.cache_dir)
    except ColonSLAMError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for mode, r in result.items():
        print(f"{mode:>21}: AUC {r['auc']:.3f} ({r['within_pairs']} within-submap, {r['cross_pairs']} "
              f"cross-exploration pairs)")
    if args.json:
        Path(args.json).write_text(json.dumps({"checkpoint": args.checkpoint, "modes": result}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
