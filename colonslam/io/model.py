"""The data model every stage shares: plain dataclasses and numpy arrays.

A submap lives in its own frame and scale (monocular SLAM): nothing here relates two submaps
geometrically. Images are read only when asked for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colonslam.errors import short
from colonslam.io.images import read_image

CAMERA_MODELS = ("pinhole", "kannala_brandt")
DISTORTION_COEFFICIENTS = {"pinhole": 0, "kannala_brandt": 4}


def is_finite_number(value) -> bool:
    """A JSON number a float computation can use: not true/false, NaN or an infinity, nor an integer
    beyond float range (JSON allows 10**400, and ``math.isfinite`` raises on it)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


@dataclass
class Camera:
    model: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k: list[float] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"model": self.model, "width": self.width, "height": self.height, "fx": self.fx,
                "fy": self.fy, "cx": self.cx, "cy": self.cy, "k": list(self.k)}

    def problem(self) -> str | None:
        """What makes these intrinsics unusable (every later stage divides by fx, fy), or None."""
        if self.model not in CAMERA_MODELS:
            return f"camera model {short(self.model)} unknown (use one of {', '.join(CAMERA_MODELS)})"
        for name in ("width", "height"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                return f"camera {name} must be a positive whole number of pixels, got {short(value)}"
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not is_finite_number(value):
                return f"camera {name} must be a finite number, got {short(value)}"
        if self.fx <= 0 or self.fy <= 0:
            return f"camera focal lengths must be positive, got fx {short(self.fx)}, fy {short(self.fy)}"
        if not (0 <= self.cx <= self.width and 0 <= self.cy <= self.height):
            return (f"camera principal point ({short(self.cx)}, {short(self.cy)}) lies outside the "
                    f"{self.width}x{self.height} image")
        needed = DISTORTION_COEFFICIENTS[self.model]
        k = list(self.k)
        if not all(is_finite_number(v) for v in k):
            return f"camera distortion coefficients k must be finite numbers, got {short(k)}"
        if needed and len(k) != needed:
            return f"camera model {self.model} needs {needed} distortion coefficients k1..k{needed}, got {len(k)}"
        if not needed and any(k):
            return (f"camera model {self.model} has no distortion, but k holds {short(k)} "
                    f"(use kannala_brandt for fisheye distortion)")
        return None


@dataclass
class Keyframe:
    image_path: Path
    frame: int
    timestamp: float | None = None
    pose: np.ndarray | None = None  # 4x4 float64, T_submap_cam: camera pose in its submap's frame

    @property
    def name(self) -> str:
        return self.image_path.name

    def load_image(self) -> np.ndarray:
        """RGB uint8 (H, W, 3); raises SequenceError naming the file when it cannot be decoded."""
        return read_image(self.image_path)


@dataclass
class Submap:
    id: int
    name: str
    keyframes: list[Keyframe]
    points: np.ndarray | None = None  # (N, 3) float32 in the submap's own frame
    colors: np.ndarray | None = None  # (N, 3) uint8
    path: Path | None = None

    @property
    def has_poses(self) -> bool:
        return bool(self.keyframes) and all(kf.pose is not None for kf in self.keyframes)

    @property
    def has_points(self) -> bool:
        return self.points is not None and len(self.points) > 0

    @property
    def frame_range(self) -> tuple[int, int]:
        return self.keyframes[0].frame, self.keyframes[-1].frame

    @property
    def time_span(self) -> tuple[float, float] | None:
        times = [kf.timestamp for kf in self.keyframes]
        if any(t is None for t in times):
            return None
        return min(times), max(times)


@dataclass
class CovisibilityLabels:
    """Ground truth: which submaps image the same location.

    The paper labels *pairs* ("which submaps are covisible"), a relation that need not be
    transitive: a submap can share wall with two others that share none. ``pairs`` holds that
    relation when the labels came as pairs (``covisible_pairs.csv``, or the simulator's); ``places``
    is always a partition, the ``labels.txt`` view the public code reads, and when ``pairs`` is None
    it is the relation too (two submaps are covisible when they are on one line).
    """

    places: list[list[int]]
    pairs: frozenset[tuple[int, int]] | None = None  # (a, b) with a < b

    def __post_init__(self) -> None:
        self._place_of = {s: p for p, place in enumerate(self.places) for s in place}
        self._partners: dict[int, set[int]] = {}
        if self.pairs is not None:
            for a, b in self.pairs:
                self._partners.setdefault(a, set()).add(b)
                self._partners.setdefault(b, set()).add(a)

    @classmethod
    def from_pairs(cls, pairs, num_submaps: int | None = None) -> CovisibilityLabels:
        """Pair labels, with the partition export that agrees with them (``places_from_pairs``)."""
        normal = frozenset((min(int(a), int(b)), max(int(a), int(b))) for a, b in pairs if int(a) != int(b))
        count = num_submaps if num_submaps is not None else 1 + max((b for _, b in normal), default=-1)
        return cls(places_from_pairs(normal, count), normal)

    @property
    def pairwise(self) -> bool:
        return self.pairs is not None

    def place_of(self, submap: int) -> int | None:
        return self._place_of.get(submap)

    def positives(self, submap: int) -> set[int]:
        """The other submaps labelled covisible with ``submap``."""
        if self.pairs is not None:
            return set(self._partners.get(submap, ()))
        place = self.place_of(submap)
        return set() if place is None else set(self.places[place]) - {submap}

    def covisible(self, a: int, b: int) -> bool:
        if a == b:
            return False
        if self.pairs is not None:
            return (min(a, b), max(a, b)) in self.pairs
        place = self.place_of(a)
        return place is not None and place == self.place_of(b)

    def is_place_start(self, submap: int) -> bool:
        """True when ``submap`` should start a new node: it is first in its place of the partition,
        or in none. For pair labels the partition is ``places_from_pairs``, the map a perfect
        localizer under the majority rule builds: a submap that shares wall with an earlier one but
        that no earlier place could take by majority is right to start a node (docs/evaluation.md)."""
        place = self.place_of(submap)
        return place is None or self.places[place][0] == submap

    def revisited_places(self) -> list[list[int]]:
        return [place for place in self.places if len(place) > 1]

    def pair_list(self) -> list[tuple[int, int]]:
        """Every covisible pair (a < b), sorted: the pairs themselves, or those of the partition."""
        if self.pairs is not None:
            return sorted(self.pairs)
        return sorted((a, b) for place in self.places for i, a in enumerate(place) for b in place[i + 1:])


def places_from_pairs(pairs: frozenset[tuple[int, int]], num_submaps: int) -> list[list[int]]:
    """The partition a perfect localizer under the majority rule builds from pair labels.

    Submaps in order: each joins the earlier place where most members are covisible with it (the
    one with most such members; ties: the earlier place), else starts a place. Scoring this
    partition as a map against the pairs gives no false localization, so ``labels.txt`` written
    from it never contradicts the pairs it came from. Only places of more than one submap are kept.
    """
    places: list[list[int]] = []
    for submap in range(num_submaps):
        best, best_count = None, 0
        for index, members in enumerate(places):
            count = sum((min(m, submap), max(m, submap)) in pairs for m in members)
            if 2 * count > len(members) and count > best_count:
                best, best_count = index, count
        if best is None:
            places.append([submap])
        else:
            places[best].append(submap)
    return [p for p in places if len(p) > 1]


@dataclass
class Sequence:
    name: str
    root: Path
    submaps: list[Submap]
    camera: Camera | None = None
    fps: float | None = None
    source: str | None = None
    labels: CovisibilityLabels | None = None

    def __len__(self) -> int:
        return len(self.submaps)

    def __getitem__(self, submap_id: int) -> Submap:
        return self.submaps[submap_id]

    @property
    def num_keyframes(self) -> int:
        return sum(len(s.keyframes) for s in self.submaps)
