"""``MAP/registration.json``: the node registrations of a map, read with one-line errors, written atomically.

The file sits beside ``map.json`` and can be deleted at any time (``colonslam register`` rebuilds
it). It records the settings it was computed with and, per node, the members it was computed for,
so that a later run reuses every node whose members and settings are unchanged.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colonslam.errors import MapError, short
from colonslam.io.atomic import atomic_write_text
from colonslam.io.jsonfile import read_json
from colonslam.register.model import NodeRegistration, SubmapPlacement

FILE_NAME = "registration.json"
FORMAT = "colonslam-registration"
VERSION = 1


@dataclass
class RegistrationFile:
    """The whole document: the registrations and the settings they were computed with."""

    registrations: dict[int, NodeRegistration] = field(default_factory=dict)
    settings: dict = field(default_factory=dict)


def registration_path(map_dir: str | Path) -> Path:
    map_dir = Path(map_dir)
    return map_dir.parent / FILE_NAME if map_dir.suffix == ".json" and not map_dir.is_dir() else map_dir / FILE_NAME


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _finite(value) -> bool:
    try:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    except OverflowError:
        return False


def _matrix(value, shape: tuple[int, ...], what: str, path: Path) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=object)
        ok = array.shape == shape and all(_finite(v) for v in array.ravel())
    except (ValueError, TypeError):
        ok = False
    if not ok:
        raise MapError(path, f"{what} must be {' x '.join(map(str, shape))} finite numbers, got {short(value)}")
    return np.asarray(value, np.float64)


def _placement(entry, where: str, path: Path) -> SubmapPlacement:
    if not isinstance(entry, dict):
        raise MapError(path, f"{where} must be an object, got {short(entry)}")
    for key in ("submap", "registered", "scale", "rotation", "translation", "inliers", "residual"):
        if key not in entry:
            raise MapError(path, f"{where} has no '{key}'")
    if not _is_int(entry["submap"]) or entry["submap"] < 0:
        raise MapError(path, f"{where}: 'submap' must be a non-negative integer id, got {short(entry['submap'])}")
    if not isinstance(entry["registered"], bool):
        raise MapError(path, f"{where}: 'registered' must be true or false, got {short(entry['registered'])}")
    if not _finite(entry["scale"]) or entry["scale"] <= 0:
        raise MapError(path, f"{where}: 'scale' must be a positive number, got {short(entry['scale'])}")
    rotation = _matrix(entry["rotation"], (3, 3), f"{where}: 'rotation'", path)
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4) or np.linalg.det(rotation) < 0:
        raise MapError(path, f"{where}: 'rotation' is not a rotation matrix (orthonormal, determinant +1)")
    translation = _matrix(entry["translation"], (3,), f"{where}: 'translation'", path)
    if not _is_int(entry["inliers"]) or entry["inliers"] < 0:
        raise MapError(path, f"{where}: 'inliers' must be a non-negative integer, got {short(entry['inliers'])}")
    if not _finite(entry["residual"]) or entry["residual"] < 0:
        raise MapError(path, f"{where}: 'residual' must be a non-negative number, got {short(entry['residual'])}")
    note, via = entry.get("note", ""), entry.get("via")
    if not isinstance(note, str):
        raise MapError(path, f"{where}: 'note' must be text, got {short(note)}")
    if via is not None and (not _is_int(via) or via < 0):
        raise MapError(path, f"{where}: 'via' must be a submap id or null, got {short(via)}")
    return SubmapPlacement(submap=entry["submap"], registered=entry["registered"], scale=entry["scale"],
                           rotation=rotation, translation=translation, inliers=entry["inliers"],
                           residual=entry["residual"], note=note, via=via)


def _node(entry, index: int, path: Path) -> NodeRegistration:
    where = f"nodes[{index}]"
    if not isinstance(entry, dict):
        raise MapError(path, f"{where} must be an object, got {short(entry)}")
    for key in ("node", "reference", "members", "submaps"):
        if key not in entry:
            raise MapError(path, f"{where} has no '{key}'")
    node, reference, members, submaps = entry["node"], entry["reference"], entry["members"], entry["submaps"]
    if not _is_int(node) or node < 0:
        raise MapError(path, f"{where}: 'node' must be a non-negative integer id, got {short(node)}")
    if not isinstance(members, list) or not members or not all(_is_int(s) and s >= 0 for s in members) \
            or len(set(members)) != len(members):
        raise MapError(path, f"{where}: 'members' must be a non-empty list of distinct submap ids, got {short(members)}")
    if reference not in members or not _is_int(reference):
        raise MapError(path, f"{where}: 'reference' {short(reference)} is not one of its members {short(members)}")
    if not isinstance(submaps, list):
        raise MapError(path, f"{where}: 'submaps' must be a list")
    placements = {}
    for i, item in enumerate(submaps):
        placement = _placement(item, f"{where}.submaps[{i}]", path)
        if placement.submap not in members or placement.submap in placements:
            raise MapError(path, f"{where}.submaps[{i}]: submap {placement.submap} is not a member or is listed twice")
        placements[placement.submap] = placement
    if set(placements) != set(members):
        missing = sorted(set(members) - set(placements))
        raise MapError(path, f"{where}: no placement for member(s) {short(missing)}")
    return NodeRegistration(node=node, reference=reference, members=list(members), placements=placements)


def read_registration_file(map_dir: str | Path) -> RegistrationFile:
    """The map's registration document; empty when the map has none. A bad file is a ``MapError``
    naming it, never a partial result."""
    path = registration_path(map_dir)
    if not path.exists():
        return RegistrationFile()
    data = read_json(path, MapError, "JSON for a registration")
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else None
        raise MapError(path, f"not a ColonSLAM registration (format {short(found)}, expected {FORMAT!r})")
    if data.get("version") != VERSION or isinstance(data.get("version"), bool):
        raise MapError(path, f"registration version {short(data.get('version'))} is not supported "
                             f"(this ColonSLAM reads version {VERSION})")
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise MapError(path, f"'settings' must be an object, got {short(settings)}")
    nodes = data.get("nodes")
    if not isinstance(nodes, list):
        raise MapError(path, "'nodes' must be a list")
    registrations: dict[int, NodeRegistration] = {}
    for i, entry in enumerate(nodes):
        reg = _node(entry, i, path)
        if reg.node in registrations:
            raise MapError(path, f"nodes[{i}]: node {reg.node} is registered twice")
        registrations[reg.node] = reg
    return RegistrationFile(registrations, settings)


def read_registration(map_dir: str | Path) -> dict[int, NodeRegistration]:
    """Node id -> its registration; an empty dict when the map has no ``registration.json``."""
    return read_registration_file(map_dir).registrations


def write_registration(map_dir: str | Path, regs: dict[int, NodeRegistration], settings: dict | None = None) -> Path:
    """Write ``registration.json`` in one rename: a reader sees the old file or the new one, never half."""
    path = registration_path(map_dir)
    document = {"format": FORMAT, "version": VERSION, "settings": dict(settings or {}),
                "nodes": [regs[n].to_dict() for n in sorted(regs)]}
    atomic_write_text(path, json.dumps(document, indent=1) + "\n")
    return path
