"""``colonslam info``: read a sequence folder (checking every image unless told not to) and summarise it."""

from __future__ import annotations

from colonslam.io.sequence import read_sequence
from colonslam.io.summary import format_summary


def info_command(args) -> int:
    sequence = read_sequence(args.sequence, check_images=not args.no_check_images)
    print(format_summary(sequence))
    return 0
