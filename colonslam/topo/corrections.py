"""Corrections a person makes to a map: explicit decisions that override the algorithm's.

A correction says which submaps change place, in submap ids only (node ids are renumbered by a
correction, submap ids never are): ``move`` puts submaps into the node holding another submap or
into a new node, ``split`` takes submaps out of their node into a new one, ``merge`` joins the
nodes of two submaps. Each records who made it, when, and what it overrode (the decision or the
earlier correction that had placed each submap), so a corrected map says which of its places a
person vouched for. The corrected map is the recorded decisions replayed, then the corrections
applied in order; nodes are numbered by their first submap in processing order and edges join
the nodes of consecutive submaps, exactly as if the algorithm had decided so.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

KINDS = ("move", "split", "merge")


@dataclass
class Correction:
    kind: str
    submaps: list[int]  # the submaps that change node (merge: those of the node that is merged away)
    target: int | None = None  # move/merge: they join the node holding this submap; None: a new node
    who: str = ""
    when: str = ""
    note: str = ""
    overrides: list[dict] = field(default_factory=list)  # per submap: what had placed it, see overridden()

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Correction:
        if not isinstance(data, dict):
            raise ValueError(f"a correction must be an object, got {type(data).__name__}")
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown correction field {sorted(unknown)[0]!r}")
        correction = cls(**data)
        if correction.kind not in KINDS:
            raise ValueError(f"unknown correction kind {correction.kind!r} (expected one of {', '.join(KINDS)})")
        if (not isinstance(correction.submaps, list) or not correction.submaps
                or not all(_is_id(s) for s in correction.submaps)):
            raise ValueError(f"correction {correction.kind}: 'submaps' must be a non-empty list of submap ids")
        if correction.target is not None and not _is_id(correction.target):
            raise ValueError(f"correction {correction.kind}: 'target' must be a submap id or null")
        for name in ("who", "when", "note"):
            if not isinstance(getattr(correction, name), str):
                raise ValueError(f"correction {correction.kind}: '{name}' must be text")
        if not isinstance(correction.overrides, list) or not all(isinstance(o, dict) for o in correction.overrides):
            raise ValueError(f"correction {correction.kind}: 'overrides' must be a list of objects")
        return correction


def _is_id(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


@dataclass(frozen=True)
class Placement:
    """A map as node lists (members in processing order), edges and the final position."""

    nodes: list[list[int]]
    edges: list[tuple[int, int]]
    position: int | None


def place(order: list[int], node_key: dict[int, object], steps: list[tuple[int, bool]]) -> Placement:
    """Nodes numbered by first submap in ``order``; ``steps`` are (submap, adds_edge) for localized
    submaps in processing order, each edge joining the previous position to the submap's node."""
    numbering: dict[object, int] = {}
    nodes: list[list[int]] = []
    for s in order:
        if s not in node_key:
            continue
        key = node_key[s]
        if key not in numbering:
            numbering[key] = len(nodes)
            nodes.append([])
        nodes[numbering[key]].append(s)
    edges: set[tuple[int, int]] = set()
    position = None
    for s, adds_edge in steps:
        node = numbering[node_key[s]]
        if position is not None and adds_edge and position != node:
            edges.add((min(position, node), max(position, node)))
        position = node
    return Placement(nodes=nodes, edges=sorted(edges), position=position)


def apply_corrections(nodes: list[list[int]], order: list[int], steps: list[tuple[int, bool]],
                      corrections: list[Correction]) -> Placement:
    """The map after ``corrections``, from its node lists as the decisions left them.

    Raises ValueError naming the correction that does not fit (a submap not in the map, a split
    of submaps from different nodes, a merge of a node with itself).
    """
    key: dict[int, object] = {s: ("node", n) for n, members in enumerate(nodes) for s in members}
    for index, c in enumerate(corrections):
        where = f"correction {index + 1} ({c.kind})"
        missing = [s for s in [*c.submaps, *([c.target] if c.target is not None else [])] if s not in key]
        if missing:
            raise ValueError(f"{where}: submap {missing[0]} is not in the map")
        if c.target is not None and c.target in c.submaps:
            raise ValueError(f"{where}: submap {c.target} cannot join its own node")
        sources = {key[s] for s in c.submaps}
        if c.kind == "split":
            if len(sources) != 1 or c.target is not None:
                raise ValueError(f"{where}: a split takes submaps of one node into a new node")
            rest = [s for s, k in key.items() if k in sources and s not in c.submaps]
            if not rest:
                raise ValueError(f"{where}: a split must leave at least one submap in the node")
        if c.kind == "merge":
            if c.target is None or len(sources) != 1 or key[c.target] in sources:
                raise ValueError(f"{where}: a merge joins the nodes of two different submaps")
            c_members = [s for s, k in key.items() if k in sources]
            if sorted(c_members) != sorted(c.submaps):
                raise ValueError(f"{where}: a merge moves every submap of the merged node")
        new_key = key[c.target] if c.target is not None else ("correction", index)
        for s in c.submaps:
            key[s] = new_key
    return place(order, key, steps)


def overridden(submap: int, placed_by: dict) -> dict:
    """The record of what a correction overrides for one submap (``placed_by``: the decision's
    fields, or ``{"correction": i}`` for an earlier correction)."""
    return {"submap": submap, **placed_by}


def describe(correction: Correction, node_of: dict[int, int] | None = None) -> str:
    """One line for people: 'moved submap 12 into the node of submap 3 (alice, 2026-...)'."""
    c = correction
    listing = ", ".join(str(s) for s in c.submaps)
    noun = "submap" if len(c.submaps) == 1 else "submaps"

    def node(s: int) -> str:
        return f"node {node_of[s]}" if node_of and s in node_of else f"the node of submap {s}"

    if c.kind == "merge":  # the merged node is gone afterwards: name it by its submaps
        text = f"merged the node of {noun} {listing} into {node(c.target)}"
    elif c.kind == "split":
        text = f"split {noun} {listing} off into a new node"
    elif c.target is None:
        text = f"moved {noun} {listing} into a new node"
    else:
        text = f"moved {noun} {listing} into {node(c.target)}"
    who = ", ".join(x for x in (c.who, c.when) if x)
    return text + (f" ({who})" if who else "")
