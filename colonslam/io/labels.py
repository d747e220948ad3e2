"""``labels.txt``: one line per place, chronological submap ids joined by '-' (e.g. ``3-7-12``)."""

from __future__ import annotations

from pathlib import Path

from colonslam.errors import MapError, SequenceError, warn
from colonslam.io.atomic import atomic_write_text
from colonslam.io.model import CovisibilityLabels
from colonslam.io.paths import check_regular_file


def parse_labels(text: str, num_submaps: int | None = None, source: str | Path = "labels.txt"
                 ) -> CovisibilityLabels:
    places: list[list[int]] = []
    seen: dict[int, int] = {}
    for line_no, line in enumerate(text.splitlines(), start=1):
        line = line.replace(" ", "").replace("\t", "")
        if not line:
            continue
        place = []
        for token in line.split("-"):
            if not (token.isascii() and token.isdigit()):  # '¹' passes isdigit() but is no id
                raise SequenceError(source, f"line {line_no}: {token!r} is not a submap id")
            submap = int(token)
            if num_submaps is not None and submap >= num_submaps:
                raise SequenceError(source, f"line {line_no}: submap {submap} is not in the sequence "
                                            f"(it has {num_submaps} submaps, ids 0-{num_submaps - 1})")
            if submap in seen:
                raise SequenceError(source, f"line {line_no}: submap {submap} is listed twice "
                                            f"(already on line {seen[submap]})")
            seen[submap] = line_no
            place.append(submap)
        places.append(sorted(place))  # chronological: the earliest submap starts the place
    return CovisibilityLabels(places)


def read_labels(path: str | Path, num_submaps: int | None = None) -> CovisibilityLabels:
    path = Path(path)
    check_regular_file(path, SequenceError, "labels file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SequenceError(path, f"cannot read labels ({exc})") from None
    return parse_labels(text, num_submaps, path)


def format_labels(labels: CovisibilityLabels) -> str:
    return "".join("-".join(str(s) for s in place) + "\n" for place in labels.places)


def write_labels(path: str | Path, labels: CovisibilityLabels) -> None:
    atomic_write_text(path, format_labels(labels))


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
    own = root / "labels.txt" if root is not None else None
    if labels_path is None:
        if own is None:
            raise MapError(map_file, "the map does not name its sequence: pass --labels FILE")
        if not own.is_file():
            raise MapError(map_file, f"no ground truth: its sequence {root} has no labels.txt (pass --labels FILE)")
        return read_labels(own, num_submaps=count)
    labels_path = Path(labels_path)
    if not labels_path.is_file():
        raise SequenceError(labels_path, "labels file does not exist")
    owner = labels_path.resolve().parent
    if root is not None and is_sequence_folder(owner) and owner != root.resolve():
        raise SequenceError(labels_path, f"these are the labels of the sequence {owner}, but the map was built "
                                         f"from {root}")
    labels = read_labels(labels_path, num_submaps=count if count is not None else max(used, default=-1) + 1)
    if own is not None and own.is_file() and labels_path.resolve() != own.resolve():
        if read_labels(own, num_submaps=count).places != labels.places:
            warn(labels_path, f"differs from the sequence's own {own}; scoring with {labels_path}")
    elif not is_sequence_folder(owner):
        warn(labels_path, "not inside a sequence folder, so it cannot be checked to belong to the map's sequence "
                          "(only its submap ids were checked)")
    return labels
