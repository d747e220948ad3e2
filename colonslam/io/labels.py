"""Ground-truth labels, in either of two files (docs/formats.md).

- ``labels.txt``: a partition, one line per place, chronological submap ids joined by '-'
  (``3-7-12``); the format ColonSLAM's public code reads.
- ``covisible_pairs.csv``: the paper's pairwise relation, a header line ``submap_a,submap_b`` then
  one covisible pair per line (``3,7``). Not necessarily transitive, so it says more than a
  partition; when a sequence holds both, the pairs are the ground truth and labels.txt their export.

A file is read as pairs when its first line is that header, else as a partition, so ``--labels``
takes either.
"""

from __future__ import annotations

from pathlib import Path

from colonslam.errors import MapError, SequenceError, short, warn
from colonslam.io.atomic import atomic_write_text
from colonslam.io.model import CovisibilityLabels
from colonslam.io.paths import check_regular_file

LABELS_FILE = "labels.txt"
PAIRS_FILE = "covisible_pairs.csv"
PAIRS_HEADER = "submap_a,submap_b"


def _submap_id(token: str, line_no: int, num_submaps: int | None, source: str | Path) -> int:
    if not (token.isascii() and token.isdigit()):  # '¹' passes isdigit() but is no id
        raise SequenceError(source, f"line {line_no}: {short(token)} is not a submap id")
    submap = int(token)
    if num_submaps is not None and submap >= num_submaps:
        raise SequenceError(source, f"line {line_no}: submap {submap} is not in the sequence "
                                    f"(it has {num_submaps} submaps, ids 0-{num_submaps - 1})")
    return submap


def is_pairs_text(text: str) -> bool:
    first = next((line for line in text.splitlines() if line.strip()), "")
    return first.replace(" ", "").replace("\t", "").lstrip("\ufeff").lower() == PAIRS_HEADER


def parse_pairs(text: str, num_submaps: int | None = None, source: str | Path = PAIRS_FILE) -> CovisibilityLabels:
    pairs: set[tuple[int, int]] = set()
    header_seen = False
    for line_no, line in enumerate(text.splitlines(), start=1):
        line = line.replace(" ", "").replace("\t", "").lstrip("\ufeff")
        if not line:
            continue
        if not header_seen:
            if line.lower() != PAIRS_HEADER:
                raise SequenceError(source, f"line {line_no}: expected the header {PAIRS_HEADER!r}")
            header_seen = True
            continue
        tokens = line.split(",")
        if len(tokens) != 2:
            raise SequenceError(source, f"line {line_no}: expected two submap ids 'a,b', got {len(tokens)} fields")
        a, b = (_submap_id(t, line_no, num_submaps, source) for t in tokens)
        if a == b:
            raise SequenceError(source, f"line {line_no}: submap {a} paired with itself")
        pairs.add((a, b))
    return CovisibilityLabels.from_pairs(pairs, num_submaps)


def parse_labels(text: str, num_submaps: int | None = None, source: str | Path = LABELS_FILE
                 ) -> CovisibilityLabels:
    """Either format (``is_pairs_text`` decides)."""
    if is_pairs_text(text):
        return parse_pairs(text, num_submaps, source)
    places: list[list[int]] = []
    seen: dict[int, int] = {}
    for line_no, line in enumerate(text.splitlines(), start=1):
        line = line.replace(" ", "").replace("\t", "")
        if not line:
            continue
        place = []
        for token in line.split("-"):
            submap = _submap_id(token, line_no, num_submaps, source)
            if submap in seen:
                raise SequenceError(source, f"line {line_no}: submap {submap} is listed twice "
                                            f"(already on line {seen[submap]})")
            seen[submap] = line_no
            place.append(submap)
        places.append(sorted(place))  # chronological: the earliest submap starts the place
    return CovisibilityLabels(places)


def read_labels(path: str | Path, num_submaps: int | None = None) -> CovisibilityLabels:
    path = Path(path)
    check_regular_file(path, SequenceError, "labels file (labels.txt or covisible_pairs.csv)")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SequenceError(path, f"cannot read labels ({exc})") from None
    return parse_labels(text, num_submaps, path)


def own_labels_path(root: str | Path) -> Path | None:
    """The file holding a sequence's own ground truth: its pairs when it has them, else labels.txt."""
    for name in (PAIRS_FILE, LABELS_FILE):
        candidate = Path(root) / name
        if candidate.exists():
            return candidate
    return None


def read_sequence_labels(root: str | Path, num_submaps: int) -> CovisibilityLabels | None:
    path = own_labels_path(root)
    return None if path is None else read_labels(path, num_submaps)


def format_labels(labels: CovisibilityLabels) -> str:
    return "".join("-".join(str(s) for s in place) + "\n" for place in labels.places)


def format_pairs(labels: CovisibilityLabels) -> str:
    return PAIRS_HEADER + "\n" + "".join(f"{a},{b}\n" for a, b in labels.pair_list())


def write_labels(path: str | Path, labels: CovisibilityLabels) -> None:
    atomic_write_text(path, format_labels(labels))


def write_sequence_labels(root: str | Path, labels: CovisibilityLabels) -> None:
    """labels.txt always (the partition export); covisible_pairs.csv when the labels are pairs
    (pairs first, so an interrupted write never leaves new pairs beside old places unnoticed)."""
    root = Path(root)
    if labels.pairwise:
        atomic_write_text(root / PAIRS_FILE, format_pairs(labels))
    elif (root / PAIRS_FILE).exists():
        (root / PAIRS_FILE).unlink()
    write_labels(root / LABELS_FILE, labels)


def labels_for_map(map_file: Path, sequence_root: Path | None, used: list[int],
                   labels_path: str | Path | None = None) -> CovisibilityLabels:
    """The ground truth to score a map with, after every check that can be made.

    The map's submap ids must exist in its sequence; ``--labels`` from another sequence's folder is
    refused, and labels whose origin cannot be checked (a lone file) are accepted with a warning.
    """
    from colonslam.io.layout import find_submap_dirs, is_sequence_folder

    root = Path(sequence_root) if sequence_root is not None else None
    if root is not None and not root.is_dir():
        raise MapError(map_file, f"its sequence folder {root} does not exist (moved or deleted?); put it back "
                                 f"or edit 'sequence' in map.json")
    count = len(find_submap_dirs(root)) if root is not None else None
    if count is not None and used and max(used) >= count:
        raise MapError(map_file, f"the map uses submap {max(used)}, but its sequence {root} has only {count} "
                                 f"submaps (ids 0-{count - 1}): not the sequence the map was built from")
    own = own_labels_path(root) if root is not None else None
    if labels_path is None:
        if root is None:
            raise MapError(map_file, "the map does not name its sequence: pass --labels FILE")
        if own is None or not own.is_file():
            raise MapError(map_file, f"no ground truth: its sequence {root} has no labels.txt nor "
                                     f"{PAIRS_FILE} (pass --labels FILE)")
        return read_labels(own, num_submaps=count)
    labels_path = Path(labels_path)
    check_regular_file(labels_path, SequenceError, "labels file (labels.txt or covisible_pairs.csv)")
    if not labels_path.is_file():
        raise SequenceError(labels_path, "labels file does not exist")
    owner = labels_path.resolve().parent
    if root is not None and is_sequence_folder(owner) and owner != root.resolve():
        raise SequenceError(labels_path, f"these are the labels of the sequence {owner}, but the map was built "
                                         f"from {root}")
    labels = read_labels(labels_path, num_submaps=count if count is not None else max(used, default=-1) + 1)
    if own is not None and own.is_file() and labels_path.resolve() != own.resolve():
        if read_labels(own, num_submaps=count).pair_list() != labels.pair_list():
            warn(labels_path, f"differs from the sequence's own {own}; scoring with {labels_path}")
    elif not is_sequence_folder(owner):
        warn(labels_path, "not inside a sequence folder, so it cannot be checked to belong to the map's sequence "
                          "(only its submap ids were checked)")
    return labels
