"""Map reuse (docs/algorithm.md): localize a second exploration of the same colon in a saved map.

No node is created. A failure widens the search window by one hop (the uncertainty about where
the endoscope is grows); a success resets it. After more than ``lost_after`` failures in a row
the state is lost: the next success is trusted as a position but adds no traversability edge,
since nothing says how the endoscope got there. The walk starts lost (whole-map search) unless
a start node is given. Localized submaps join their node in memory, so later submaps of the
second exploration can be recognised against them too (under negative ids, ``query_key``); the
saved map is never modified. The rules are the loop's own (``topo/rules.py``) and the working
copy changes only through ``TopologicalMap.apply``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from colonslam import __version__
from colonslam.errors import MapError
from colonslam.io.atomic import atomic_write_text
from colonslam.io.jsonfile import read_json
from colonslam.io.model import Sequence
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import Decision, TopologicalMap, corrected
from colonslam.topo.rules import search_window
from colonslam.topo.settings import Settings
from colonslam.topo.slam import ColonSLAM

LOCALIZATION_FORMAT = "colonslam-localization"
LOCALIZATION_VERSION = 1


def query_key(submap_id: int) -> int:
    """Map submaps keep their ids; the second exploration's submaps get negative keys in memory."""
    return -(submap_id + 1)


@dataclass
class ReuseResult:
    decisions: list[Decision]
    edges_added: list[tuple[int, int]] = field(default_factory=list)
    lost_events: int = 0
    config: dict = field(default_factory=dict)

    @property
    def localized(self) -> int:
        return sum(1 for d in self.decisions if d.node is not None)

    def results_text(self) -> str:
        """The public code's reuse format: ``<submap>: <node>``, -1 when not localized."""
        return "".join(f"{d.submap}: {-1 if d.node is None else d.node}\n" for d in self.decisions)


def check_map_matches_sequence(tmap: TopologicalMap, sequence: Sequence, source: Path | str) -> None:
    missing = [s for members in tmap.nodes for s in members if s >= len(sequence)]
    if missing:
        raise MapError(source, f"map refers to submap {missing[0]} but its sequence {sequence.root} has "
                               f"{len(sequence)} submaps")


def localize(tmap: TopologicalMap, map_sequence: Sequence, query: Sequence, scorer=None, matcher=None,
             config: Settings | SLAMConfig | None = None, start_node: int | None = None,
             on_decision: Callable[[Decision], None] | None = None) -> ReuseResult:
    """The second exploration's decisions against a copy of ``tmap`` (which is left as it was)."""
    check_map_matches_sequence(tmap, map_sequence, map_sequence.root)
    if start_node is not None and not 0 <= start_node < len(tmap.nodes):
        raise MapError(None, f"start node {start_node} is not in the map (it has {len(tmap.nodes)} nodes)")
    working = corrected(tmap.decisions, tmap.corrections, config=tmap.config)  # a person's corrections count
    working.position = start_node
    engine = ColonSLAM(config, scorer, matcher, tmap=working)
    config = engine.config
    for members in working.nodes:
        for s in members:
            keyframes, descriptors = engine.admit(map_sequence[s])
            engine.remember(s, keyframes, descriptors)
    result = ReuseResult([], config=engine.recorded_config())
    failures = 0
    lost = start_node is None
    for submap in query.submaps:
        start, start_cpu = time.perf_counter(), time.process_time()
        key = query_key(submap.id)
        keyframes, descriptors = engine.admit(submap)
        position = working.position
        hops = config.m + failures if config.prior else None
        window = search_window(working, position, hops)
        found = engine.search(key, keyframes, descriptors, window)
        if found.node is None:
            failures += 1
            if failures > config.lost_after and not lost:
                lost = True
                result.lost_events += 1
        adds_edge = found.node is not None and not lost and position is not None
        new_edge = adds_edge and found.node != position and not working.graph.has_edge(position, found.node)
        decision = found.decision(key, window, position, new_node=False, adds_edge=adds_edge)
        working.apply(decision)
        if found.node is not None:
            engine.remember(key, keyframes, descriptors)
            failures, lost = 0, False
        if new_edge:
            result.edges_added.append((min(position, found.node), max(position, found.node)))
        decision = dataclasses.replace(decision, submap=submap.id,
                                       elapsed_ms=(time.perf_counter() - start) * 1000.0,
                                       cpu_ms=(time.process_time() - start_cpu) * 1000.0)
        result.decisions.append(decision)
        if on_decision is not None:
            on_decision(decision)
    return result


def save_localization(result: ReuseResult, out_dir: str | Path, map_dir: str | Path, sequence_root: str | Path
                      ) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    base = out_dir.resolve()
    payload = {"format": LOCALIZATION_FORMAT, "version": LOCALIZATION_VERSION,
               "map": os.path.relpath(Path(map_dir).resolve(), base),
               "sequence": os.path.relpath(Path(sequence_root).resolve(), base),
               "config": result.config,
               "summary": {"submaps": len(result.decisions), "localized": result.localized,
                           "lost_events": result.lost_events},
               "edges_added": [list(e) for e in result.edges_added],
               "decisions": [d.to_dict() for d in result.decisions],
               "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
               "colonslam_version": __version__}
    atomic_write_text(out_dir / "localization.json", json.dumps(payload, indent=1) + "\n")
    atomic_write_text(out_dir / "results.txt", result.results_text())
    return out_dir


def load_localization(path: str | Path) -> tuple[dict, list[Decision]]:
    path = Path(path)
    path = path / "localization.json" if path.is_dir() else path
    data = read_json(path, MapError, "JSON for a localization", "localization file",
                     missing="localization file does not exist")
    if not isinstance(data, dict) or data.get("format") != LOCALIZATION_FORMAT:
        raise MapError(path, f"not a ColonSLAM localization file (expected format {LOCALIZATION_FORMAT!r})")
    if data.get("version") != LOCALIZATION_VERSION:
        raise MapError(path, f"localization version {data.get('version')!r} is not supported")
    try:
        return data, [Decision.from_dict(d) for d in data["decisions"]]
    except (KeyError, TypeError) as exc:
        raise MapError(path, f"malformed localization ({exc})") from None
