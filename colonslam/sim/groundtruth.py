"""Ground truth from geometry: the wall each keyframe saw, covisibility, places, label statistics.

The wall is cut into cells of ``cell_s_mm`` along the colon x ``cell_angle_bins`` around it; cells
are attached to the tissue, so deformation between passes does not move them. A keyframe
*observes* a cell when the cell covers at least ``min_pixels_per_cell`` of its pixels no farther
than ``max_range_mm``: far wall that is still imaged with some texture counts, a sliver of wall at
the edge of the lumen does not. A submap observes the union of what its keyframes observed.

Two relations, one definition of "wall seen" (docs/evaluation.md has the measurements behind them):

- **keyframes** are covisible when they observed a common piece of wall: the overlap coefficient
  |A n B| / min(|A|, |B|) of their cell sets reaches ``keyframe_threshold``. This is what image
  matching can see; it is what the LightGlue checks and the training pairs are measured against.
- **submaps** are covisible, the paper's pair labels ("they observe the same location"), when the
  ``place_measure`` of their walls reaches ``place_threshold``: by default the overlap coefficient,
  so a short submap whose wall lies mostly inside a longer one's is covisible with it. The relation
  is not transitive and is kept as pairs (``covisible_pairs.csv``); ``labels.txt`` is its partition
  export (``places_from_pairs``), which a perfect localizer under the majority rule rebuilds.
"""

from __future__ import annotations

import itertools
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from colonslam.errors import SequenceError
from colonslam.io.jsonfile import read_json
from colonslam.io.model import CovisibilityLabels
from colonslam.io.paths import check_regular_file
from colonslam.sim.config import GroundTruthConfig

GROUND_TRUTH_DIR = "ground_truth"
KEYFRAME_CELLS = "keyframe_cells.npz"


@dataclass
class KeyframeCells:
    """Per keyframe, the wall cells it observed and how many pixels each covered (a ragged array)."""

    offsets: np.ndarray  # (K + 1,) int64: keyframe k owns cells[offsets[k]:offsets[k + 1]]
    cells: np.ndarray  # (N,) int64 cell ids: s_bin * angle_bins + angle_bin
    pixels: np.ndarray  # (N,) int32

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def of(self, k: int) -> np.ndarray:
        return self.cells[self.offsets[k]:self.offsets[k + 1]]

    @classmethod
    def from_lists(cls, per_keyframe: list[tuple[np.ndarray, np.ndarray]]) -> KeyframeCells:
        sizes = [len(ids) for ids, _ in per_keyframe]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        cells = np.concatenate([ids for ids, _ in per_keyframe]) if per_keyframe else np.zeros(0)
        pixels = np.concatenate([n for _, n in per_keyframe]) if per_keyframe else np.zeros(0)
        return cls(offsets, cells.astype(np.int64), pixels.astype(np.int32))

    def incidence(self) -> np.ndarray:
        """(K, C) boolean: keyframe k observed cell c, over the C distinct cells any keyframe saw."""
        distinct, column = np.unique(self.cells, return_inverse=True)
        out = np.zeros((len(self), len(distinct)), bool)
        rows = np.repeat(np.arange(len(self)), np.diff(self.offsets))
        out[rows, column] = True
        return out

    def save(self, path: Path) -> None:
        from colonslam.io.atomic import atomic_path

        with atomic_path(path) as tmp, open(tmp, "wb") as handle:
            np.savez_compressed(handle, offsets=self.offsets, cells=self.cells, pixels=self.pixels)

    @classmethod
    def load(cls, path: Path) -> KeyframeCells:
        check_regular_file(path, SequenceError, "ground-truth file")
        try:
            with np.load(path) as data:
                return cls(data["offsets"], data["cells"], data["pixels"])
        except FileNotFoundError:
            raise SequenceError(path, "missing ground-truth file (simulate the sequence again)") from None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise SequenceError(path, f"unreadable ground-truth keyframe cells ({exc})") from None


def observed_cells(s: np.ndarray, theta: np.ndarray, range_mm: np.ndarray, config: GroundTruthConfig
                   ) -> tuple[np.ndarray, np.ndarray]:
    """One keyframe's observed cells and their pixel counts, from its per-pixel wall coordinates."""
    ok = np.isfinite(range_mm) & (range_mm <= config.max_range_mm) & np.isfinite(s) & np.isfinite(theta)
    bins = config.cell_angle_bins
    cell = (np.floor(s[ok] / config.cell_s_mm).astype(np.int64) * bins
            + np.floor(np.mod(theta[ok], 2 * np.pi) / (2 * np.pi) * bins).astype(np.int64) % bins)
    ids, counts = np.unique(cell, return_counts=True)
    keep = counts >= config.min_pixels_per_cell
    return ids[keep], counts[keep]


def submap_walls(incidence: np.ndarray, submap_of_keyframe: np.ndarray, num_submaps: int) -> np.ndarray:
    """(S, C) boolean: the union of the cells observed by each submap's keyframes."""
    walls = np.zeros((num_submaps, incidence.shape[1]), bool)
    np.logical_or.at(walls, np.asarray(submap_of_keyframe), incidence)
    return walls


def jaccard(sets: np.ndarray) -> np.ndarray:
    """(n, n) |A n B| / |A u B| of the rows of a boolean incidence matrix (1 on the diagonal)."""
    x = sets.astype(np.float32)
    inter = x @ x.T
    size = x.sum(axis=1)
    union = size[:, None] + size[None, :] - inter
    out = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    np.fill_diagonal(out, 1.0)
    return out.astype(np.float64)


def overlap_coefficient(sets: np.ndarray) -> np.ndarray:
    """(n, n) |A n B| / min(|A|, |B|): 1 when one set lies inside the other."""
    x = sets.astype(np.float32)
    inter = x @ x.T
    size = x.sum(axis=1)
    smaller = np.minimum(size[:, None], size[None, :])
    out = np.divide(inter, smaller, out=np.zeros_like(inter), where=smaller > 0)
    np.fill_diagonal(out, 1.0)
    return out.astype(np.float64)


def keyframe_covisibility(cells: KeyframeCells) -> np.ndarray:
    """(K, K) overlap coefficient of the keyframes' observed cells (what image matching can see)."""
    return overlap_coefficient(cells.incidence())


PLACE_MEASURES = {"overlap": overlap_coefficient, "jaccard": jaccard}
MEASURE_TEXT = {"overlap": "overlap coefficient |A n B| / min(|A|, |B|) of the wall cells two submaps observed",
                "jaccard": "Jaccard index |A n B| / |A u B| of the wall cells two submaps observed"}


def submap_overlap(cells: KeyframeCells, submap_of_keyframe: np.ndarray, num_submaps: int,
                   measure: str = "jaccard") -> np.ndarray:
    """(S, S) ``measure`` ("overlap" or "jaccard") of the submaps' observed walls."""
    return PLACE_MEASURES[measure](submap_walls(cells.incidence(), submap_of_keyframe, num_submaps))


def covisible_pairs(overlap: np.ndarray, threshold: float) -> frozenset[tuple[int, int]]:
    """Submap pairs (a < b) whose wall measure reaches the threshold: the pair labels."""
    a, b = np.nonzero(np.triu(overlap >= threshold, 1))
    return frozenset(zip(a.tolist(), b.tolist()))


def places_from_overlap(overlap: np.ndarray, threshold: float) -> list[list[int]]:
    """Chronological single linkage: a submap joins the place of its most-overlapping earlier submap."""
    place_of: list[int] = []
    places: list[list[int]] = []
    for i in range(len(overlap)):
        earlier = overlap[i, :i]
        if i and earlier.max() >= threshold:
            place = place_of[int(np.argmax(earlier))]
            places[place].append(i)
        else:
            place = len(places)
            places.append([i])
        place_of.append(place)
    return places


@dataclass
class LabelStatistics:
    submaps: int
    places: int  # places with more than one submap
    submaps_in_places: int
    local_revisits: int
    long_term_revisits: int
    covisible_pairs: int  # submap pairs whose overlap reaches the place threshold
    largest_place: int = 0  # submaps in the largest place
    widest_place_mm: float = 0.0  # largest spread of a place's camera positions along the colon

    def to_dict(self) -> dict:
        return dict(self.__dict__)

    def format(self) -> str:
        return (f"{self.submaps} submaps; {self.places} places seen by more than one submap "
                f"({self.submaps_in_places} submaps, at most {self.largest_place} per place, "
                f"camera spread up to {self.widest_place_mm:.0f} mm); revisits: {self.local_revisits} local, "
                f"{self.long_term_revisits} long-term; {self.covisible_pairs} covisible submap pairs")


def revisit_kinds(places: list[list[int]], spans: list[tuple[float, float]], config: GroundTruthConfig
                  ) -> list[tuple[int, int, str]]:
    """(submap, previous member of its place, 'local' | 'long_term') for every revisit."""
    out = []
    for members in places:
        for prev, cur in itertools.pairwise(members):
            gap = spans[cur][0] - spans[prev][1]
            local = gap < config.local_revisit_seconds and cur - prev <= config.local_revisit_submaps
            out.append((cur, prev, "local" if local else "long_term"))
    return out


def label_statistics(places: list[list[int]], overlap: np.ndarray, spans: list[tuple[float, float]],
                     config: GroundTruthConfig, camera_s: list[tuple[float, float]] | None = None
                     ) -> LabelStatistics:
    kinds = revisit_kinds(places, spans, config)
    multi = [p for p in places if len(p) > 1]
    iu = np.triu_indices(len(overlap), 1)
    widest = 0.0
    if camera_s is not None:
        for members in multi:
            lo = min(camera_s[m][0] for m in members)
            hi = max(camera_s[m][1] for m in members)
            widest = max(widest, hi - lo)
    return LabelStatistics(submaps=len(overlap), places=len(multi), submaps_in_places=sum(len(p) for p in multi),
                           local_revisits=sum(k == "local" for *_, k in kinds),
                           long_term_revisits=sum(k == "long_term" for *_, k in kinds),
                           covisible_pairs=int((overlap[iu] >= config.place_threshold).sum()),
                           largest_place=max((len(p) for p in places), default=0),
                           widest_place_mm=round(widest, 1))


def labels_from_places(places: list[list[int]]) -> CovisibilityLabels:
    """Only places seen by more than one submap get a line: a submap on no line starts a node."""
    return CovisibilityLabels([sorted(p) for p in places if len(p) > 1])


@dataclass
class Places:
    """The ground truth of one sequence: the pair relation, its partition, what they came from."""

    cells: KeyframeCells  # the wall each keyframe observed
    overlap: np.ndarray  # (S, S) submap wall measure (GroundTruthConfig.place_measure)
    places: list[list[int]]  # the partition export, places of more than one submap
    revisits: list[tuple[int, int, str]]
    statistics: LabelStatistics
    labels: CovisibilityLabels  # the pairs (what evaluation scores with) and the partition


def derive_places(observed: list[tuple[np.ndarray, np.ndarray]], submap_of_keyframe: np.ndarray,
                  spans: list[tuple[float, float]], camera_s: list[tuple[float, float]],
                  config: GroundTruthConfig) -> Places:
    """Everything labels.txt and covisibility.json say, from the wall each keyframe observed
    (``observed_cells`` per keyframe, in keyframe order)."""
    cells = KeyframeCells.from_lists(observed)
    overlap = submap_overlap(cells, submap_of_keyframe, len(spans), config.place_measure)
    labels = CovisibilityLabels.from_pairs(covisible_pairs(overlap, config.place_threshold), len(spans))
    places = labels.places
    return Places(cells, overlap, places, revisit_kinds(places, spans, config),
                  label_statistics(places, overlap, spans, config, camera_s), labels)


def _json(path: Path, data) -> None:
    from colonslam.io.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(data, separators=(",", ":")) + "\n")


def write_places(folder: Path, places: Places, config: GroundTruthConfig) -> None:
    """``covisibility.json``, ``statistics.json`` and ``keyframe_cells.npz`` (each written atomically)."""
    folder.mkdir(parents=True, exist_ok=True)
    places.cells.save(folder / KEYFRAME_CELLS)
    _json(folder / "covisibility.json", {
        "measure": MEASURE_TEXT[config.place_measure], "place_measure": config.place_measure,
        "place_threshold": config.place_threshold, "keyframe_threshold": config.keyframe_threshold,
        "keyframe_measure": "overlap coefficient |A n B| / min(|A|, |B|) of the wall cells two keyframes observed",
        "cell_s_mm": config.cell_s_mm, "cell_angle_bins": config.cell_angle_bins, "max_range_mm": config.max_range_mm,
        "min_pixels_per_cell": config.min_pixels_per_cell,
        "overlap": np.round(places.overlap, 4).tolist(), "places": places.places,
        "revisits": [{"submap": a, "previous": b, "kind": k} for a, b, k in places.revisits]})
    _json(folder / "statistics.json", places.statistics.to_dict())


@dataclass
class GroundTruth:
    """What ``ground_truth/`` holds, for evaluation and training code."""

    root: Path
    keyframes: list[dict]  # submap, image, frame, t, T_world_cam, segment, centerline_s, phase
    submaps: list[dict]
    covisibility: np.ndarray  # (S, S) submap overlap (the place relation)
    centerline: dict
    statistics: dict
    place_threshold: float = 0.5
    keyframe_threshold: float = 0.1

    def world_poses(self, submap: int) -> np.ndarray:
        return np.array([k["T_world_cam"] for k in self.keyframes if k["submap"] == submap])

    def keyframe_cells(self) -> KeyframeCells:
        return KeyframeCells.load(self.root / KEYFRAME_CELLS)


def _load_json(path: Path):
    return read_json(path, SequenceError, what="ground-truth file", missing="missing ground-truth file")


def ground_truth_dir(sequence_root: str | Path) -> Path:
    root = Path(sequence_root) / GROUND_TRUTH_DIR
    if not root.is_dir():
        raise SequenceError(root, "no simulator ground truth here (only `colonslam simulate` writes it)")
    return root


@dataclass
class Covisibility:
    """The place relation of a simulated sequence, without the heavy per-keyframe records."""

    overlap: np.ndarray  # (S, S) submap overlap
    place_threshold: float
    keyframe_threshold: float
    places: list[list[int]]


def read_covisibility(sequence_root: str | Path) -> Covisibility:
    """``ground_truth/covisibility.json`` alone: what training and evaluation need per sequence."""
    path = ground_truth_dir(sequence_root) / "covisibility.json"
    data = _load_json(path)
    try:
        if "place_threshold" not in data:
            raise KeyError("place_threshold (simulated by an older ColonSLAM: simulate it again)")
        return Covisibility(np.asarray(data["overlap"], np.float64), float(data["place_threshold"]),
                            float(data["keyframe_threshold"]), [list(map(int, p)) for p in data["places"]])
    except (KeyError, TypeError, ValueError) as exc:
        raise SequenceError(path, f"malformed ground-truth covisibility ({exc})") from None


def read_ground_truth(sequence_root: str | Path) -> GroundTruth:
    root = ground_truth_dir(sequence_root)
    covis = read_covisibility(sequence_root)
    return GroundTruth(root=root, keyframes=_load_json(root / "keyframes.json"),
                       submaps=_load_json(root / "submaps.json"), covisibility=covis.overlap,
                       centerline=_load_json(root / "centerline.json"),
                       statistics=_load_json(root / "statistics.json"), place_threshold=covis.place_threshold,
                       keyframe_threshold=covis.keyframe_threshold)


def read_simulation_seed(sequence_root: str | Path) -> int | None:
    """The seed a simulated sequence was made with (None for other sequences): provenance for model cards."""
    path = Path(sequence_root) / GROUND_TRUTH_DIR / "simulation.json"
    if not path.is_file():  # also a FIFO, which would block the read
        return None
    try:
        return int(json.loads(path.read_text(encoding="utf-8"))["seed"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def keyframe_covisibility_of(sequence_root: str | Path, keyframes: list) -> tuple[np.ndarray, float] | None:
    """(K, K) keyframe covisibility in the order of ``keyframes`` and its threshold; None when the
    sequence carries no simulator ground truth (a user's own labelled data)."""
    root = Path(sequence_root) / GROUND_TRUTH_DIR
    if not (root / KEYFRAME_CELLS).is_file():
        return None
    truth = read_ground_truth(sequence_root)
    where = {(k["submap_name"], k["image"]): i for i, k in enumerate(truth.keyframes)}
    try:
        order = np.array([where[(kf.image_path.parent.parent.name, kf.image_path.name)] for kf in keyframes])
    except KeyError as exc:
        raise SequenceError(root / "keyframes.json", f"keyframe {exc} of the sequence is not in the ground truth") \
            from None
    full = keyframe_covisibility(truth.keyframe_cells())
    return full[np.ix_(order, order)].astype(np.float32), truth.keyframe_threshold
