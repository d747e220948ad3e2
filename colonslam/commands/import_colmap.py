"""``colonslam import-colmap``: COLMAP sparse models and their images -> a sequence folder."""

from __future__ import annotations

from colonslam.io.colmap import import_colmap
from colonslam.io.summary import format_summary


def import_colmap_command(args) -> int:
    sequence = import_colmap(args.sparse_dir, args.images_dir, args.out, link=args.link, fps=args.fps)
    print(f"wrote {args.out}")
    print(format_summary(sequence))
    return 0
