"""Fold the heads of checkpoints that share one backbone into one MLP, and calibrate it in the loop.

    .venv/bin/python bench/ensemble.py --checkpoint A.pt --checkpoint B.pt ... \\
        --val data/val --out L-ensemble.pt [--cache-dir data/cache] [--precision-floor 0.9]

The folded head's logits are the mean of the heads' (``colonslam.training.ensemble``: first layers
stacked, hidden layers block-diagonal, last layer averaged); the result is an ordinary checkpoint,
calibrated as training calibrates (``colonslam.training.threshold``). Prints, per scoring mode, the
threshold chosen and the loop's pooled P / R / F0.5 there, as ``bench/recalibrate.py`` does.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from recalibrate import report_calibration

from colonslam.training.data import find_sequences
from colonslam.training.ensemble import ensemble_checkpoint


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="fold checkpoints' heads (one backbone) into one, calibrated")
    parser.add_argument("--checkpoint", action="append", required=True, help="two or more, same backbone")
    parser.add_argument("--val", nargs="+", required=True, help="labelled validation sequences")
    parser.add_argument("--out", required=True)
    parser.add_argument("--cache-dir")
    parser.add_argument("--precision-floor", type=float)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if len(args.checkpoint) < 2:
        print("error: --checkpoint: give two or more checkpoints to fold", file=sys.stderr)
        return 2
    return report_calibration(lambda: ensemble_checkpoint(
        args.checkpoint, find_sequences(args.val), Path(args.out), args.cache_dir, args.precision_floor))


if __name__ == "__main__":
    sys.exit(main())
