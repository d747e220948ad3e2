"""Ground truth from geometry: which wall each submap saw, covisibility, places, label statistics.

The wall is cut into cells of ``cell_s_mm`` along the colon x ``cell_angle_bins`` around it. A
submap *observes* a cell when its keyframes saw it (closer than ``max_depth_mm``, where the wall
is lit well enough to image) in at least ``min_pixels_per_cell`` pixels in total. Two submaps are
covisible when the overlap coefficient of their cell sets, |A n B| / min(|A|, |B|), reaches
``overlap_threshold`` (0.3 by default).

Places (lines of labels.txt) come from that non-transitive relation by chronological complete
linkage: submaps are taken in order; each joins the existing place all of whose members it is
covisible with (the one with the highest mean overlap when several qualify), else it starts a new
place. So every pair of submaps on one line images a common piece of wall, and each submap is on
at most one line. A revisit (a later member of a place) is *local* when the place was last seen
less than ``local_revisit_seconds`` before and at most ``local_revisit_submaps`` submaps earlier,
*long-term* otherwise.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from colonslam.errors import SequenceError
from colonslam.io.model import CovisibilityLabels
from colonslam.sim.config import GroundTruthConfig

GROUND_TRUTH_DIR = "ground_truth"


def observed_cells(s_maps: list[np.ndarray], theta_maps: list[np.ndarray], range_maps: list[np.ndarray],
                   config: GroundTruthConfig, stride: int = 2) -> dict[int, int]:
    """Cell id -> number of pixels (at ``stride``, rescaled to full resolution) that saw it."""
    counts: dict[int, int] = {}
    bins = config.cell_angle_bins
    for s, theta, rng in zip(s_maps, theta_maps, range_maps):
        s, theta, rng = s[::stride, ::stride], theta[::stride, ::stride], rng[::stride, ::stride]
        ok = np.isfinite(rng) & (rng < config.max_depth_mm) & np.isfinite(s)
        cell = (np.floor(s[ok] / config.cell_s_mm).astype(np.int64) * bins
                + np.floor(theta[ok] / (2 * np.pi) * bins).astype(np.int64) % bins)
        ids, n = np.unique(cell, return_counts=True)
        for i, c in zip(ids.tolist(), n.tolist()):
            counts[i] = counts.get(i, 0) + c * stride * stride
    return counts


def cell_set(counts: dict[int, int], config: GroundTruthConfig) -> set[int]:
    return {c for c, n in counts.items() if n >= config.min_pixels_per_cell}


def overlap_matrix(cells: list[set[int]]) -> np.ndarray:
    n = len(cells)
    out = np.eye(n)
    for i in range(n):
        for j in range(i + 1, n):
            small = min(len(cells[i]), len(cells[j]))
            out[i, j] = out[j, i] = len(cells[i] & cells[j]) / small if small else 0.0
    return out


def places_from_overlap(overlap: np.ndarray, threshold: float) -> list[list[int]]:
    places: list[list[int]] = []
    for i in range(len(overlap)):
        best, best_score = None, -1.0
        for p, members in enumerate(places):
            scores = overlap[i, members]
            if (scores >= threshold).all() and scores.mean() > best_score:
                best, best_score = p, float(scores.mean())
        if best is None:
            places.append([i])
        else:
            places[best].append(i)
    return places


@dataclass
class LabelStatistics:
    submaps: int
    places: int  # places with more than one submap
    submaps_in_places: int
    local_revisits: int
    long_term_revisits: int
    covisible_pairs: int

    def to_dict(self) -> dict:
        return dict(self.__dict__)

    def format(self) -> str:
        return (f"{self.submaps} submaps; {self.places} places seen by more than one submap "
                f"({self.submaps_in_places} submaps); revisits: {self.local_revisits} local, "
                f"{self.long_term_revisits} long-term; {self.covisible_pairs} covisible pairs")


def revisit_kinds(places: list[list[int]], spans: list[tuple[float, float]], config: GroundTruthConfig
                  ) -> list[tuple[int, int, str]]:
    """(submap, previous member of its place, 'local' | 'long_term') for every revisit."""
    out = []
    for members in places:
        for prev, cur in zip(members[:-1], members[1:]):
            gap = spans[cur][0] - spans[prev][1]
            local = gap < config.local_revisit_seconds and cur - prev <= config.local_revisit_submaps
            out.append((cur, prev, "local" if local else "long_term"))
    return out


def label_statistics(places: list[list[int]], overlap: np.ndarray, spans: list[tuple[float, float]],
                     config: GroundTruthConfig) -> LabelStatistics:
    kinds = revisit_kinds(places, spans, config)
    multi = [p for p in places if len(p) > 1]
    iu = np.triu_indices(len(overlap), 1)
    return LabelStatistics(submaps=len(overlap), places=len(multi), submaps_in_places=sum(len(p) for p in multi),
                           local_revisits=sum(k == "local" for *_, k in kinds),
                           long_term_revisits=sum(k == "long_term" for *_, k in kinds),
                           covisible_pairs=int((overlap[iu] >= config.overlap_threshold).sum()))


def labels_from_places(places: list[list[int]]) -> CovisibilityLabels:
    """Only places seen by more than one submap get a line: a submap on no line starts a node."""
    return CovisibilityLabels([sorted(p) for p in places if len(p) > 1])


@dataclass
class GroundTruth:
    """What ``ground_truth/`` holds, for evaluation and training code."""

    root: Path
    keyframes: list[dict]  # submap, image, frame, t, T_world_cam, segment, centerline_s, phase
    submaps: list[dict]
    covisibility: np.ndarray
    centerline: dict
    statistics: dict

    def world_poses(self, submap: int) -> np.ndarray:
        return np.array([k["T_world_cam"] for k in self.keyframes if k["submap"] == submap])


def read_ground_truth(sequence_root: str | Path) -> GroundTruth:
    root = Path(sequence_root) / GROUND_TRUTH_DIR
    if not root.is_dir():
        raise SequenceError(root, "no simulator ground truth here (only `colonslam simulate` writes it)")

    def load(name: str):
        path = root / name
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SequenceError(path, "missing ground-truth file") from None
        except json.JSONDecodeError as exc:
            raise SequenceError(path, f"not valid JSON (line {exc.lineno}: {exc.msg})") from None

    covis = load("covisibility.json")
    return GroundTruth(root=root, keyframes=load("keyframes.json"), submaps=load("submaps.json"),
                       covisibility=np.asarray(covis["overlap"], float), centerline=load("centerline.json"),
                       statistics=load("statistics.json"))


def read_simulation_seed(sequence_root: str | Path) -> int | None:
    """The seed a simulated sequence was made with (None for other sequences): provenance for model cards."""
    path = Path(sequence_root) / GROUND_TRUTH_DIR / "simulation.json"
    try:
        return int(json.loads(path.read_text(encoding="utf-8"))["seed"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
