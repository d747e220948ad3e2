"""Place labels made in the browser: the model (plain data) and its file (labels.txt plus a sidecar).

An annotator says, of one submap, "same place as submap N", "new place" or "unsure". Places are
sets of submaps; labels.txt lists each place on a line (ColonSLAM's format, what ``colonslam
evaluate`` reads). A submap not labelled yet, or marked unsure, is on no line. The sidecar
``<labels>.annotation.json`` keeps what labels.txt cannot say: which submaps are unsure, and who
labelled what and when. Both are rewritten atomically after every change, under a file lock, so
two explorers writing the same file never leave it half-written (the last write wins and the
other explorer reloads it when it notices).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from colonslam.errors import SequenceError
from colonslam.io.atomic import atomic_write_text
from colonslam.io.jsonfile import read_json
from colonslam.io.labels import format_labels, is_pairs_text, read_labels
from colonslam.io.model import CovisibilityLabels
from colonslam.io.paths import check_regular_file

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows: the atomic rename alone keeps the file whole
    fcntl = None

SAME, NEW, UNSURE = "same", "new", "unsure"
CHOICES = (SAME, NEW, UNSURE)
SIDECAR_FORMAT = "colonslam-annotation"


@dataclass(frozen=True)
class Annotations:
    """Labelled places (each a set of submap ids) and the submaps marked unsure."""

    places: tuple[frozenset[int], ...] = ()
    unsure: frozenset[int] = frozenset()

    @classmethod
    def from_labels(cls, labels: CovisibilityLabels | None, unsure: set[int] = frozenset(),
                    complete_for: int | None = None) -> Annotations:
        """With ``complete_for`` (the number of submaps), the labels are someone's whole ground
        truth: a submap on no line is a place of its own, as ``colonslam evaluate`` reads it
        (simulated labels.txt files list only places seen by more than one submap)."""
        places = tuple(frozenset(p) for p in (labels.places if labels else []) if p)
        labelled = set().union(*places) if places else set()
        if complete_for is not None:
            places += tuple(frozenset({s}) for s in range(complete_for) if s not in labelled and s not in unsure)
            labelled = set().union(*places) if places else set()
        return cls(places=places, unsure=frozenset(set(unsure) - labelled))

    @property
    def labelled(self) -> set[int]:
        return set().union(*self.places) if self.places else set()

    def place_of(self, submap: int) -> frozenset[int] | None:
        return next((p for p in self.places if submap in p), None)

    def status(self, submap: int) -> str | None:
        """'same' (shares a place), 'new' (alone in its place), 'unsure', or None (not labelled)."""
        place = self.place_of(submap)
        if place is not None:
            return SAME if len(place) > 1 else NEW
        return UNSURE if submap in self.unsure else None

    def labels(self) -> CovisibilityLabels:
        return CovisibilityLabels(sorted((sorted(p) for p in self.places), key=lambda p: p[0]))

    def assign(self, submap: int, choice: str, target: int | None = None) -> Annotations:
        """The annotations after one click. "same as N" puts ``submap`` into N's place (or makes
        a place of the two when N is not labelled yet); it leaves whatever place it was in."""
        if choice not in CHOICES:
            raise ValueError(f"unknown choice {choice!r}")
        if choice == SAME and (target is None or target == submap):
            raise ValueError("'same place' needs another submap")
        places = [p - {submap} for p in self.places]
        places = [p for p in places if p]
        unsure = set(self.unsure) - {submap}
        if choice == NEW:
            places.append(frozenset({submap}))
        elif choice == UNSURE:
            unsure.add(submap)
        else:
            joined = next((p for p in places if target in p), frozenset({target}))
            places = [p for p in places if p is not joined] + [joined | {submap}]
            unsure.discard(target)
        return Annotations(places=tuple(places), unsure=frozenset(unsure))


@dataclass(frozen=True)
class Act:
    """One click, for the record: who said what about which submap, and when."""

    submap: int
    choice: str
    target: int | None
    who: str
    when: str = field(default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds"))


def sidecar_path(labels_path: Path) -> Path:
    return labels_path.with_name(labels_path.name + ".annotation.json")


class LabelStore:
    """labels.txt and its sidecar on disk; notices when another process rewrote them."""

    def __init__(self, path: str | Path, num_submaps: int):
        self.path, self.num_submaps = Path(path), num_submaps
        self.sidecar = sidecar_path(self.path)
        self.lock_path = self.path.with_name(self.path.name + ".lock")
        self._seen: tuple | None = None
        self.log: list[dict] = []

    def _signature(self) -> tuple:
        def one(p: Path):
            try:
                st = p.stat()
                return st.st_mtime_ns, st.st_size, st.st_ino
            except FileNotFoundError:
                return None
        return one(self.path), one(self.sidecar)

    def changed_on_disk(self) -> bool:
        return self._signature() != self._seen

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        """Exclusive access across processes; a lock file this call created is removed again when the
        work fails (refused labels must not leave a stray ``.lock`` beside someone's file)."""
        if fcntl is None:
            yield
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        created = not self.lock_path.exists()
        check_regular_file(self.lock_path, SequenceError, "lock file")  # opening a FIFO to write waits forever
        with open(self.lock_path, "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            except BaseException:
                if created:
                    self.lock_path.unlink(missing_ok=True)
                raise
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def load(self) -> Annotations:
        """What is on disk now (nothing yet: no labels). Bad labels are a one-line error.

        A labels file without an annotation record was not made here: it is taken whole, every
        submap labelled (one on no line is a place of its own), so the explorer scores it exactly
        as ``colonslam evaluate`` does. With a record, the submaps on no line are the ones still
        to label (a "new place" click writes its own line).
        """
        with self._locked():
            signature = self._signature()
            labels = read_labels(self.path, self.num_submaps) if self.path.exists() else None
            complete = labels is not None and not self.sidecar.exists()
            unsure, log = self._read_sidecar()
        self._seen, self.log = signature, log
        return Annotations.from_labels(labels, unsure, complete_for=self.num_submaps if complete else None)

    def _read_sidecar(self) -> tuple[set[int], list[dict]]:
        if not self.sidecar.exists():
            return set(), []
        try:
            data = read_json(self.sidecar, SequenceError, "JSON for an annotation record", "annotation record")
        except SequenceError as exc:
            raise SequenceError(self.sidecar, f"{exc.reason}; move it away to start the record afresh (the labels "
                                              f"themselves are in {self.path.name})") from None
        if not isinstance(data, dict) or data.get("format") != SIDECAR_FORMAT:
            raise SequenceError(self.sidecar, f"not a ColonSLAM annotation record (expected format "
                                              f"{SIDECAR_FORMAT!r})")
        unsure = data.get("unsure", [])
        if not isinstance(unsure, list) or not all(isinstance(s, int) and 0 <= s < self.num_submaps
                                                   for s in unsure):
            raise SequenceError(self.sidecar, f"'unsure' must list submap ids 0-{self.num_submaps - 1}")
        log = data.get("log", [])
        return set(unsure), log if isinstance(log, list) else []

    def save(self, annotations: Annotations, act: Act | None) -> None:
        """labels.txt first (what evaluation reads), then the sidecar; each by an atomic rename."""
        with self._locked():
            if act is not None:
                self.log.append({"submap": act.submap, "choice": act.choice, "target": act.target,
                                 "who": act.who, "when": act.when})
            atomic_write_text(self.path, format_labels(annotations.labels()))
            record = {"format": SIDECAR_FORMAT, "version": 1, "labels": self.path.name,
                      "unsure": sorted(annotations.unsure), "log": self.log}
            atomic_write_text(self.sidecar, json.dumps(record, indent=1) + "\n")
            self._seen = self._signature()

    def who_labelled(self) -> dict[int, dict]:
        """The last act on each submap (who and when), from the record."""
        last: dict[int, dict] = {}
        for entry in self.log:
            if isinstance(entry, dict) and isinstance(entry.get("submap"), int):
                last[entry["submap"]] = entry
        return last


def check_annotatable(path: Path) -> None:
    """Annotation writes places (labels.txt's format): it must not overwrite a pairs file with them."""
    if not path.is_file():
        return
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return  # read_labels says what is wrong with it
    if is_pairs_text(text):
        raise SequenceError(path, "holds pair labels (covisible_pairs.csv format); --annotate writes places in "
                                  "labels.txt's format and would replace them: pass a labels.txt or a new file")


def check_writable(path: Path) -> None:
    """Fail before serving, not at the first click: the folder must exist and take a new file."""
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise SequenceError(path, f"its folder {folder} does not exist")
    if path.exists() and not path.is_file():
        raise SequenceError(path, "is not a file")
    if not os.access(folder, os.W_OK):
        raise SequenceError(path, f"cannot write in {folder}")


def undo(history: list[Annotations], current: Annotations) -> tuple[Annotations, list[Annotations]]:
    """The previous annotations and the shorter history (unchanged when there is nothing to undo)."""
    if not history:
        return current, history
    return history[-1], history[:-1]

