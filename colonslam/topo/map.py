"""The topological map: places (nodes) holding submaps, traversability edges, per-submap decisions.

Saved as a folder: ``map.json`` (everything), ``results.txt`` (ColonSLAM's
result format) and ``map.graphml`` (for graph tools). The decisions alone determine the map, which is what makes replay possible.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import networkx as nx

from colonslam import __version__
from colonslam.errors import MapError, SequenceError
from colonslam.io.atomic import atomic_directory, atomic_path, atomic_write_text
from colonslam.io.jsonfile import read_json
from colonslam.io.layout import find_submap_dirs
from colonslam.topo.corrections import Correction, apply_corrections
from colonslam.topo.map_schema import TRIGGERS, check_header, check_map_document

MAP_FORMAT = "colonslam-map"
MAP_VERSION = 1
MAP_VERSION_CORRECTED = 2  # a map holding corrections (topo/corrections.py); others stay version 1
__all__ = ["MAP_FORMAT", "MAP_VERSION", "MAP_VERSION_CORRECTED", "TRIGGERS", "Decision", "TopologicalMap",
           "corrected", "export_graphml", "is_map_folder", "load_map", "replay", "save_map"]


@dataclass
class Decision:
    """How one submap was placed. ``node`` is None only when map reuse failed to localize it."""

    submap: int
    node: int | None
    new_node: bool
    trigger: str
    score_l: float | None = None
    lg_matches: int | None = None
    window: list[int] = field(default_factory=list)
    candidates: list[dict] = field(default_factory=list)  # [{"node": int, "score": float}], best first
    previous_position: int | None = None
    elapsed_ms: float = 0.0
    cpu_ms: float = 0.0  # CPU time of the process meanwhile: unlike wall time, barely moved by other programs
    adds_edge: bool = True  # False only in map reuse, for the first success after being lost

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Decision:
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


class TopologicalMap:
    """Nodes are ids 0..n-1 in creation order; each holds its submaps in the order they joined."""

    def __init__(self, config: dict | None = None, sequence_root: Path | None = None):
        self.nodes: list[list[int]] = []
        self._node_of: dict[int, int] = {}
        self.graph = nx.Graph()
        self.decisions: list[Decision] = []
        self.corrections: list[Correction] = []  # a person's overrides, applied after the decisions
        self.derived_from: Path | None = None  # the map these corrections were made on
        self.position: int | None = None
        self.config: dict = dict(config or {})
        self.sequence_root = sequence_root
        self.created = datetime.now(timezone.utc).isoformat(timespec="seconds")

    # --- building
    def apply(self, decision: Decision) -> None:
        """Update nodes, edges and position from one decision: the only way the map changes.

        A decision with ``new_node`` creates the node (the next id; a decision read back from
        map.json names that id already), so node creation happens here and nowhere else. A
        decision with no node (map reuse failed to localize) changes nothing but the record.
        """
        previous = self.position
        if decision.new_node:
            if decision.node not in (None, len(self.nodes)):
                raise ValueError(f"decision for submap {decision.submap} creates node {decision.node}, "
                                 f"expected {len(self.nodes)}")
            decision.node = len(self.nodes)
            self.nodes.append([])
            self.graph.add_node(decision.node)
        if decision.node is not None:
            self.nodes[decision.node].append(decision.submap)
            self._node_of[decision.submap] = decision.node
            if previous is not None and decision.adds_edge and previous != decision.node:
                self.graph.add_edge(previous, decision.node)
            self.position = decision.node
        self.decisions.append(decision)

    # --- queries
    @property
    def edges(self) -> list[tuple[int, int]]:
        return sorted((min(a, b), max(a, b)) for a, b in self.graph.edges)

    def node_of(self, submap: int) -> int | None:
        return self._node_of.get(submap)

    @property
    def num_submaps(self) -> int:
        return sum(len(members) for members in self.nodes)

    def results_text(self) -> str:
        return "".join(f"{node}: [{', '.join(str(s) for s in members)}]\n"
                       for node, members in enumerate(self.nodes))

    def to_json(self, map_dir: Path) -> dict:
        sequence = None
        if self.sequence_root is not None:
            sequence = os.path.relpath(Path(self.sequence_root).resolve(), Path(map_dir).resolve())
        document = {"format": MAP_FORMAT, "version": MAP_VERSION_CORRECTED if self.corrections else MAP_VERSION,
                    "sequence": sequence, "config": self.config,
                    "nodes": [{"id": i, "submaps": members} for i, members in enumerate(self.nodes)],
                    "edges": [list(e) for e in self.edges],
                    "decisions": [d.to_dict() for d in self.decisions],
                    "created": self.created, "colonslam_version": __version__}
        if self.corrections:
            document["corrections"] = [c.to_dict() for c in self.corrections]
        if self.derived_from is not None:
            document["derived_from"] = os.path.relpath(Path(self.derived_from).resolve(), Path(map_dir).resolve())
        return document


def to_graphml_graph(tmap: TopologicalMap) -> nx.Graph:
    """A copy of the graph with GraphML-safe attributes (scalars only) for Gephi, yEd, networkx."""
    graph = nx.Graph()
    for node, members in enumerate(tmap.nodes):
        graph.add_node(node, submaps=",".join(str(s) for s in members), num_submaps=len(members),
                       first_submap=members[0])
    graph.add_edges_from(tmap.edges)
    return graph


def export_graphml(tmap: TopologicalMap, path: str | Path) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        nx.write_graphml(to_graphml_graph(tmap), tmp)
    return path


def replay(decisions: list[Decision], k: int | None = None, config: dict | None = None) -> TopologicalMap:
    """The map as it stood after the first ``k`` decisions."""
    tmap = TopologicalMap(config)
    for decision in decisions[: len(decisions) if k is None else k]:
        tmap.apply(decision)
    return tmap


MAP_FILES = ("map.json", "results.txt", "map.graphml")


def is_map_folder(path: str | Path) -> bool:
    """True for a folder holding a saved map (what ``--overwrite`` may replace)."""
    return (Path(path) / "map.json").is_file()


def corrected(decisions: list[Decision], corrections: list[Correction], config: dict | None = None
              ) -> TopologicalMap:
    """The map the decisions make, then ``corrections`` applied (ValueError when one does not fit).

    The corrected map is built like any other, through ``apply``: each decision re-pointed at its
    submap's corrected node (nodes numbered by first submap, edges between consecutive submaps, as
    if the algorithm had decided so). Its record keeps the algorithm's own decisions; the
    corrections are the layer on top.
    """
    tmap = replay(decisions, config=config)
    if not corrections:
        return tmap
    localized = [d for d in decisions if d.node is not None]
    placement = apply_corrections(tmap.nodes, [d.submap for d in localized],
                                  [(d.submap, d.adds_edge) for d in localized], corrections)
    node_of = {s: n for n, members in enumerate(placement.nodes) for s in members}
    fixed = TopologicalMap(config, sequence_root=tmap.sequence_root)
    for d in decisions:
        node = node_of.get(d.submap) if d.node is not None else None
        fixed.apply(dataclasses.replace(d, node=node, new_node=node is not None and node == len(fixed.nodes)))
    fixed.decisions = list(decisions)
    fixed.corrections = list(corrections)
    return fixed


def save_map(tmap: TopologicalMap, map_dir: str | Path, extra: Mapping[str, str] | None = None) -> Path:
    """Write map.json, results.txt and map.graphml (and ``extra``: file name -> text, e.g. a batch
    task's record) as one folder that replaces ``map_dir`` whole.

    The folder is built beside ``map_dir`` and swapped in only when complete, so a crash at any
    point leaves either the previous map or the new one, never new map.json beside old results.
    A non-empty folder that holds no map is never replaced.
    """
    map_dir = Path(map_dir)
    if map_dir.is_dir() and any(map_dir.iterdir()) and not is_map_folder(map_dir):
        raise MapError(map_dir, "is a non-empty folder that holds no map; refusing to replace it")
    document = json.dumps(tmap.to_json(map_dir), indent=1) + "\n"
    with atomic_directory(map_dir, overwrite=True) as tmp:
        atomic_write_text(tmp / "map.json", document)
        atomic_write_text(tmp / "results.txt", tmap.results_text())
        export_graphml(tmap, tmp / "map.graphml")
        for name, text in (extra or {}).items():
            atomic_write_text(tmp / name, text)
    return map_dir


def _read_document(path: Path):
    if not path.exists():
        folder = path.parent
        siblings = folder.parent.iterdir() if folder.parent.is_dir() else []
        interrupted = sorted(p for p in siblings if p.name.startswith(f".{folder.name}.previous-"))
        if path.name == "map.json" and interrupted:
            raise MapError(path.parent, f"missing: an interrupted save left the previous map at {interrupted[0]} "
                                        f"(rename it back to {path.parent.name})")
        raise MapError(path, "map file does not exist (expected a map folder holding map.json)")
    return read_json(path, MapError, "JSON for a map")


def _check_size(data: dict, path: Path) -> None:
    """A map holds one decision per submap, so no more decisions than its sequence has submaps.

    Checked right after parsing, before the per-entry checks and the replay: on a map.json of
    hundreds of megabytes (another sequence's map, a generated file) those take a minute, and this
    answer is the same. A sequence that cannot be found or read is left to the later checks.
    """
    decisions, sequence = data.get("decisions"), data.get("sequence")
    if not isinstance(decisions, list) or not isinstance(sequence, str) or not sequence:
        return
    root = (path.parent / sequence).resolve()
    try:
        count = len(find_submap_dirs(root)) if root.is_dir() else None
    except (SequenceError, OSError):
        count = None
    if count is not None and len(decisions) > count:
        raise MapError(path, f"holds {len(decisions)} decisions (one per submap), but its sequence {root} has only "
                             f"{count} submaps: not a map of that sequence")


def _list(value, key: str, path: Path) -> list:
    if value is None:
        return []
    if not isinstance(value, list):
        raise MapError(path, f"'{key}' must be a list")
    return value


def load_map(map_dir: str | Path) -> TopologicalMap:
    """Load and check a saved map: every field, then the replayed decisions against nodes and edges."""
    map_dir = Path(map_dir)
    path = map_dir / "map.json" if map_dir.is_dir() or not map_dir.suffix else map_dir
    data = _read_document(path)
    check_header(data, path, MAP_FORMAT, (MAP_VERSION, MAP_VERSION_CORRECTED))
    _check_size(data, path)
    stored_nodes, stored_edges = check_map_document(data, path, MAP_FORMAT, (MAP_VERSION, MAP_VERSION_CORRECTED))
    decisions = [Decision.from_dict(d) for d in data["decisions"]]
    try:
        corrections = [Correction.from_dict(c) for c in _list(data.get("corrections"), "corrections", path)]
        tmap = corrected(decisions, corrections, config=data.get("config") or {})
    except (TypeError, ValueError) as exc:
        raise MapError(path, f"malformed map ({exc})") from None
    if stored_nodes != tmap.nodes or stored_edges != tmap.edges:
        raise MapError(path, "nodes/edges disagree with the recorded decisions"
                             f"{' and corrections' if corrections else ''} (file edited or corrupt)")
    sequence = data.get("sequence")
    tmap.sequence_root = (path.parent / sequence).resolve() if sequence else None
    tmap.created = data.get("created", tmap.created)
    if isinstance(data.get("derived_from"), str):
        tmap.derived_from = (path.parent / data["derived_from"]).resolve()
    return tmap
