"""``labels.txt``: one line per place, chronological submap ids joined by '-' (e.g. ``3-7-12``)."""

from __future__ import annotations

from pathlib import Path

from colonslam.errors import SequenceError
from colonslam.io.atomic import atomic_write_text
from colonslam.io.model import CovisibilityLabels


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
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SequenceError(path, f"cannot read labels ({exc})") from None
    return parse_labels(text, num_submaps, path)


def format_labels(labels: CovisibilityLabels) -> str:
    return "".join("-".join(str(s) for s in place) + "\n" for place in labels.places)


def write_labels(path: str | Path, labels: CovisibilityLabels) -> None:
    atomic_write_text(path, format_labels(labels))
