"""The topological map: places (nodes) holding submaps, traversability edges, per-submap decisions.

Saved as a folder (DESIGN.md §3.4): ``map.json`` (everything) and ``results.txt`` (ColonSLAM's
result format). The decisions alone determine the map, which is what makes replay possible.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import networkx as nx

from colonslam import __version__
from colonslam.errors import MapError
from colonslam.io.atomic import atomic_path, atomic_write_text

MAP_FORMAT = "colonslam-map"
MAP_VERSION = 1
TRIGGERS = ("first", "lightglue", "network", "none")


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
    adds_edge: bool = True  # False only in map reuse, for the first success after being lost

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Decision":
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


class TopologicalMap:
    """Nodes are ids 0..n-1 in creation order; each holds its submaps in the order they joined."""

    def __init__(self, config: dict | None = None, sequence_root: Path | None = None):
        self.nodes: list[list[int]] = []
        self._node_of: dict[int, int] = {}
        self.graph = nx.Graph()
        self.decisions: list[Decision] = []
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
        return {"format": MAP_FORMAT, "version": MAP_VERSION, "sequence": sequence,
                "config": self.config,
                "nodes": [{"id": i, "submaps": members} for i, members in enumerate(self.nodes)],
                "edges": [list(e) for e in self.edges],
                "decisions": [d.to_dict() for d in self.decisions],
                "created": self.created, "colonslam_version": __version__}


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


def save_map(tmap: TopologicalMap, map_dir: str | Path) -> Path:
    map_dir = Path(map_dir)
    map_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(map_dir / "map.json", json.dumps(tmap.to_json(map_dir), indent=1) + "\n")
    atomic_write_text(map_dir / "results.txt", tmap.results_text())
    return map_dir


def load_map(map_dir: str | Path) -> TopologicalMap:
    map_dir = Path(map_dir)
    path = map_dir / "map.json" if map_dir.is_dir() else map_dir
    if not path.exists():
        raise MapError(path, "map file does not exist (expected a map folder holding map.json)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise MapError(path, f"not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(path, f"cannot read ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != MAP_FORMAT:
        raise MapError(path, f"not a ColonSLAM map (format {data.get('format') if isinstance(data, dict) else None!r},"
                             f" expected {MAP_FORMAT!r})")
    if data.get("version") != MAP_VERSION:
        raise MapError(path, f"map version {data.get('version')!r} is not supported (this ColonSLAM reads "
                             f"version {MAP_VERSION})")
    try:
        decisions = [Decision.from_dict(d) for d in data["decisions"]]
        for d in decisions:
            if d.trigger not in TRIGGERS:
                raise ValueError(f"unknown trigger {d.trigger!r} for submap {d.submap}")
        tmap = replay(decisions, config=data.get("config") or {})
        stored_nodes = [list(n["submaps"]) for n in data["nodes"]]
        stored_edges = sorted(tuple(sorted(e)) for e in data["edges"])
    except (KeyError, TypeError, ValueError) as exc:
        raise MapError(path, f"malformed map ({exc})") from None
    if stored_nodes != tmap.nodes or stored_edges != tmap.edges:
        raise MapError(path, "nodes/edges disagree with the recorded decisions (file edited or corrupt)")
    sequence = data.get("sequence")
    tmap.sequence_root = (path.parent / sequence).resolve() if sequence else None
    tmap.created = data.get("created", tmap.created)
    return tmap
