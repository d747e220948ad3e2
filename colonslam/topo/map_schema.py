"""What a ``map.json`` must hold before anything trusts it: every field's type, range and consistency.

A map is evaluated, explored and reused long after it was written, sometimes edited by hand or
produced by another tool. Each check below names the entry and the problem, so that a bad file
is one clear line instead of a crash deep inside the evaluation or the explorer.
"""

from __future__ import annotations

import math
from pathlib import Path

from colonslam.errors import MapError, short

TRIGGERS = ("first", "lightglue", "network", "none")


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_number(value) -> bool:
    """A number a later float computation can use: not NaN or an infinity (JSON allows both), nor an
    integer too large to become a float."""
    try:
        return _is_real(value) and math.isfinite(value)
    except OverflowError:
        return False


def _ids(value, what: str, path: Path) -> list[int]:
    if not isinstance(value, list) or not all(_is_int(v) and v >= 0 for v in value):
        raise MapError(path, f"{what} must be a list of non-negative integer ids, got {short(value)}")
    return value


def check_nodes(nodes, path: Path) -> list[list[int]]:
    if not isinstance(nodes, list):
        raise MapError(path, "'nodes' must be a list")
    members, owner = [], {}
    for i, node in enumerate(nodes):
        if not isinstance(node, dict) or "submaps" not in node:
            raise MapError(path, f"nodes[{i}] must be an object with 'id' and 'submaps'")
        if node.get("id", i) != i or isinstance(node.get("id"), bool):
            raise MapError(path, f"nodes[{i}] has id {short(node.get('id'))}; node ids must be 0, 1, 2, ... in order")
        submaps = _ids(node["submaps"], f"nodes[{i}].submaps", path)
        if not submaps:
            raise MapError(path, f"node {i} holds no submaps")
        for s in submaps:
            if s in owner:
                where = "twice in node" if owner[s] == i else f"in node {owner[s]} and in node"
                raise MapError(path, f"submap {s} is listed {where} {i}; a submap belongs to exactly one node")
            owner[s] = i
        members.append(list(submaps))
    return members


def check_edges(edges, num_nodes: int, path: Path) -> list[tuple[int, int]]:
    if not isinstance(edges, list):
        raise MapError(path, "'edges' must be a list of [a, b] node pairs")
    result = []
    for i, edge in enumerate(edges):
        if not (isinstance(edge, list) and len(edge) == 2 and all(_is_int(v) for v in edge)):
            raise MapError(path, f"edges[{i}] must be a pair of node ids, got {short(edge)}")
        if not all(0 <= v < num_nodes for v in edge) or edge[0] == edge[1]:
            raise MapError(path, f"edges[{i}] = {edge} does not join two different existing nodes "
                                 f"(the map has {num_nodes})")
        result.append((min(edge), max(edge)))
    return sorted(result)


def _optional(entry: dict, key: str, check, expected: str, where: str, path: Path) -> None:
    if entry.get(key) is not None and not check(entry[key]):
        raise MapError(path, f"{where}: '{key}' must be {expected}, got {short(entry[key])}")


def check_decision(entry, index: int, num_nodes: int, seen: dict[int, int], path: Path) -> None:
    """One decision, against the map as the decisions before it built it (``num_nodes`` nodes)."""
    where = f"decisions[{index}]"
    if not isinstance(entry, dict):
        raise MapError(path, f"{where} must be an object")
    for key in ("submap", "new_node", "trigger"):
        if key not in entry:
            raise MapError(path, f"{where}: missing '{key}'")
    submap = entry["submap"]
    if not _is_int(submap) or submap < 0:
        raise MapError(path, f"{where}: 'submap' must be a non-negative integer id, got {short(submap)}")
    if submap in seen:
        raise MapError(path, f"{where}: submap {submap} was already placed by decisions[{seen[submap]}]")
    seen[submap] = index
    where = f"{where} (submap {submap})"
    if not isinstance(entry["new_node"], bool):
        raise MapError(path, f"{where}: 'new_node' must be true or false, got {short(entry['new_node'])}")
    if entry["trigger"] not in TRIGGERS:
        raise MapError(path, f"{where}: unknown trigger {short(entry['trigger'])} (one of {', '.join(TRIGGERS)})")
    node = entry.get("node")
    if node is not None and (not _is_int(node) or node < 0):
        raise MapError(path, f"{where}: 'node' must be a node id or null, got {short(node)}")
    if node is not None and entry["new_node"] and node != num_nodes:
        raise MapError(path, f"{where}: creates node {node}, but the next new node is {num_nodes}")
    if node is not None and not entry["new_node"] and node >= num_nodes:
        raise MapError(path, f"{where}: joins node {node}, which does not exist (there are {num_nodes} so far)")
    _optional(entry, "score_l", _is_number, "a finite number or null", where, path)
    _optional(entry, "lg_matches", lambda v: _is_int(v) and v >= 0, "a match count or null", where, path)
    _optional(entry, "previous_position", lambda v: _is_int(v) and v >= 0, "a node id or null", where, path)
    _optional(entry, "elapsed_ms", lambda v: _is_number(v) and v >= 0, "a duration in milliseconds", where, path)
    _optional(entry, "cpu_ms", lambda v: _is_number(v) and v >= 0, "a duration in milliseconds", where, path)
    _optional(entry, "adds_edge", lambda v: isinstance(v, bool), "true or false", where, path)
    _optional(entry, "window", lambda v: isinstance(v, list) and all(_is_int(n) for n in v),
              "a list of node ids", where, path)
    _optional(entry, "candidates", lambda v: isinstance(v, list) and all(
        isinstance(c, dict) and _is_int(c.get("node")) and _is_number(c.get("score")) for c in v),
        "a list of {\"node\": id, \"score\": finite number}", where, path)


def check_decisions(decisions, path: Path) -> None:
    if not isinstance(decisions, list):
        raise MapError(path, "'decisions' must be a list")
    seen: dict[int, int] = {}
    num_nodes = 0
    for index, entry in enumerate(decisions):
        check_decision(entry, index, num_nodes, seen, path)
        if entry.get("node") is not None and entry["new_node"]:
            num_nodes += 1


def check_header(data, path: Path, map_format: str, map_version: int | tuple[int, ...]) -> None:
    if not isinstance(data, dict) or data.get("format") != map_format:
        found = data.get("format") if isinstance(data, dict) else None
        raise MapError(path, f"not a ColonSLAM map (format {short(found)}, expected {map_format!r})")
    versions = (map_version,) if isinstance(map_version, int) else tuple(map_version)
    version = data.get("version")
    if version not in versions or isinstance(version, bool):
        raise MapError(path, f"map version {short(version)} is not supported (this ColonSLAM reads "
                             f"version {' and '.join(map(str, versions))})")
    for key in ("nodes", "edges", "decisions"):
        if key not in data:
            raise MapError(path, f"malformed map (no '{key}')")
    sequence = data.get("sequence")
    if sequence is not None and (not isinstance(sequence, str) or not sequence or "\0" in sequence):
        raise MapError(path, f"'sequence' must be the path of the sequence folder (text), got {short(sequence)}")
    if data.get("config") is not None and not isinstance(data["config"], dict):
        raise MapError(path, f"'config' must be an object, got {short(data['config'])}")
    if data.get("created") is not None and not isinstance(data["created"], str):
        raise MapError(path, f"'created' must be a date (text), got {short(data['created'])}")


def check_map_document(data, path: Path, map_format: str, map_version: int | tuple[int, ...]
                       ) -> tuple[list[list[int]], list[tuple[int, int]]]:
    """Validate a parsed ``map.json``; returns its stored (nodes, edges) for the replay to match."""
    check_header(data, path, map_format, map_version)
    nodes = check_nodes(data["nodes"], path)
    edges = check_edges(data["edges"], len(nodes), path)
    check_decisions(data["decisions"], path)
    return nodes, edges
