"""A small sequence on disk whose images the table scorer and matcher of ``topo_fakes`` can read.

Submap ``s`` holds images ``s{s}_k{k}.png`` (so the fakes know each keyframe's submap) with keyframe
times ``seconds`` apart per submap: replayed live, submap ``s`` arrives at ``(s + 1) * seconds``.
Places decide the answers: keyframes of two submaps of one place are similar and match.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from topo_fakes import TableMatcher, TableScorer

from colonslam.io.images import write_image
from colonslam.io.model import Camera

CAMERA = Camera(model="pinhole", width=48, height=32, fx=30.0, fy=30.0, cx=24.0, cy=16.0)
# in, out and back: places 0 1 2 3 4, then 2 and 1 again, then a new place, then 0
PLACES = [0, 1, 2, 3, 4, 2, 1, 5, 0]


def write_keyed_sequence(root: Path, places: list[int] = PLACES, keyframes: int = 4, seconds: float = 1.0) -> Path:
    rng = np.random.default_rng(0)
    root = Path(root)
    frame = 0
    for s, _place in enumerate(places):
        folder = root / f"{s:03d}"
        (folder / "KeyFrames").mkdir(parents=True)
        entries = []
        for k in range(keyframes):
            name = f"s{s}_k{k}.png"
            write_image(folder / "KeyFrames" / name, rng.integers(0, 255, (CAMERA.height, CAMERA.width, 3), np.uint8))
            t = s * seconds + (k + 1) * seconds / keyframes
            frame += 1
            entries.append({"image": name, "frame": frame, "t": round(t, 3)})
        (folder / "keyframes.json").write_text(json.dumps(entries))
    (root / "sequence.json").write_text(json.dumps({"format": "colonslam-sequence", "version": 1, "name": root.name,
                                                    "fps": 25.0, "camera": CAMERA.to_dict()}))
    return root


def place_models(places: list[int] = PLACES) -> tuple[TableScorer, TableMatcher]:
    same = lambda a, b: places[a[0]] == places[b[0]]  # noqa: E731
    return (TableScorer(lambda a, b: 0.99 if same(a, b) else 0.2),
            TableMatcher(lambda a, b: 300 if same(a, b) else 5))
