"""A new th_sim for an existing checkpoint (same weights), chosen by running the SLAM loop itself.

    .venv/bin/python bench/recalibrate.py --checkpoint L.pt --val data/val --out L-recalibrated.pt \\
        [--cache-dir data/cache] [--precision-floor 0.9] [--no-prior]

Each scoring mode the checkpoint serves (L, cosine on its backbone, cosine on the pre-trained one)
is swept through the loop on the labelled validation sequences
(``colonslam.training.threshold.recalibrate_checkpoint``); the checkpoint is written again with the
thresholds chosen and their provenance. Prints one line per mode: th_sim and the loop's pooled
P / R / F0.5 there. ``bench/ensemble.py`` prints its calibration the same way.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.errors import ColonSLAMError
from colonslam.features.checkpoint import DEFAULT_CHECKPOINT
from colonslam.training.data import find_sequences
from colonslam.training.threshold import recalibrate_checkpoint


def report_calibration(calibrate: Callable[[], dict]) -> int:
    """A calibrating script's exit: one line per mode, or the one-line error and exit code 2."""
    try:
        result = calibrate()
    except ColonSLAMError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for mode, c in result.items():
        loop = c["in_loop"]
        print(f"{mode:>21}: th_sim {c['threshold']:.4f}  P {loop['precision']:.3f} R {loop['recall']:.3f} "
              f"F0.5 {loop['f_beta']:.3f}  ({loop['rule']}, prior {loop['prior']})")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="re-calibrate a checkpoint's th_sim by running the loop")
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    parser.add_argument("--val", nargs="+", required=True, help="labelled validation sequences")
    parser.add_argument("--out", required=True, help="checkpoint to write (same weights, new thresholds)")
    parser.add_argument("--cache-dir")
    parser.add_argument("--precision-floor", type=float)
    parser.add_argument("--no-prior", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    return report_calibration(lambda: recalibrate_checkpoint(
        args.checkpoint, find_sequences(args.val), Path(args.out), args.cache_dir, args.precision_floor,
        prior=not args.no_prior))


if __name__ == "__main__":
    sys.exit(main())
