"""``colonslam info`` and ``colonslam import-colmap``: read the options, call the io library, print."""

from __future__ import annotations

from colonslam.io.colmap import import_colmap
from colonslam.io.sequence import read_sequence
from colonslam.io.summary import format_summary


def info_command(args) -> int:
    sequence = read_sequence(args.sequence, check_images=not args.no_check_images)
    print(format_summary(sequence))
    return 0


def import_colmap_command(args) -> int:
    sequence = import_colmap(args.sparse_dir, args.images_dir, args.out, link=args.link, fps=args.fps)
    print(f"wrote {args.out}")
    print(format_summary(sequence))
    return 0
