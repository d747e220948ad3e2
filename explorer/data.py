"""Open what the explorer shows: a map, the sequence it was built from, and optional labels."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from colonslam.errors import ColonSLAMError, MapError, SequenceError
from colonslam.evaluation.metrics import Evaluation
from colonslam.io.labels import own_labels_path, read_labels
from colonslam.io.model import CovisibilityLabels, Sequence
from colonslam.io.sequence import read_sequence
from colonslam.register.model import NodeRegistration
from colonslam.register.store import read_registration
from colonslam.topo.map import Decision, TopologicalMap, load_map
from colonslam_explorer.state import evaluate


@dataclass
class ExplorerData:
    """A loaded map with its sequence and labels. ``tmap`` is the map after its decisions and
    corrections, replayed once by ``load_map``; the explorer's end-of-replay view and its
    evaluation are taken from it (``shared.SharedMap``), not computed again."""

    tmap: TopologicalMap
    sequence: Sequence
    labels: CovisibilityLabels | None = None
    labels_source: Path | None = None
    registrations: dict[int, NodeRegistration] = field(default_factory=dict)
    registration_note: str = ""  # why a registration file that exists cannot be used
    decision_of: dict[int, Decision] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        check_compatible(self.tmap, self.sequence)
        self.decision_of = {d.submap: d for d in self.tmap.decisions}

    @cached_property
    def evaluation(self) -> Evaluation | None:
        """The whole map against its labels, worked out the first time it is asked for, then kept."""
        return evaluate(self.tmap, self.labels)

    @property
    def outcome(self) -> dict[int, str] | None:
        return None if self.evaluation is None else self.evaluation.outcome


def check_compatible(tmap: TopologicalMap, sequence: Sequence) -> None:
    used = [s for members in tmap.nodes for s in members]
    bad = [s for s in used if not 0 <= s < len(sequence)]
    if bad:
        raise MapError(sequence.root, f"the map uses submap {bad[0]}, but this sequence has only "
                                      f"{len(sequence)} submaps (is it the sequence the map was built from?)")


def load_explorer_data(map_dir: str | Path, labels: str | Path | None = None) -> ExplorerData:
    """Load everything up front so that a moved sequence or bad labels fail before serving."""
    map_dir = Path(map_dir)
    tmap = load_map(map_dir)
    root = tmap.sequence_root
    map_file = map_dir / "map.json" if map_dir.is_dir() else map_dir
    if root is None:
        raise MapError(map_file, "the map does not name its sequence folder ('sequence' is empty)")
    if not Path(root).is_dir():
        raise MapError(map_file, f"its sequence folder {root} does not exist (moved or deleted?); "
                                 f"put it back or edit 'sequence' in map.json")
    sequence = read_sequence(root)
    if labels is not None:
        labels_path = Path(labels)
        if not labels_path.is_file():
            raise SequenceError(labels_path, "labels file does not exist")
        chosen, source = read_labels(labels_path, num_submaps=len(sequence)), labels_path
    elif sequence.labels is not None:
        chosen, source = sequence.labels, own_labels_path(root)
    else:
        chosen, source = None, None
    registrations, note = load_registrations(map_dir)
    return ExplorerData(tmap=tmap, sequence=sequence, labels=chosen, labels_source=source,
                        registrations=registrations, registration_note=note)


def load_registrations(map_dir: Path) -> tuple[dict[int, NodeRegistration], str]:
    """The map's node registrations. It is a cache the map can do without, so a bad file does not
    stop the explorer: its nodes are then shown each submap in its own frame, and the panel says why."""
    try:
        return read_registration(map_dir), ""
    except ColonSLAMError as exc:
        return {}, f"registration.json cannot be used ({exc.reason})"
