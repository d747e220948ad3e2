"""Map reuse (DESIGN.md §4.3): localize a second exploration of the same colon in a saved map.

No node is created. A failure widens the search window by one hop (the uncertainty about where
the endoscope is grows); a success resets it. After more than ``lost_after`` failures in a row
the state is lost: the next success is trusted as a position but adds no traversability edge,
since nothing says how the endoscope got there. The walk starts lost (whole-map search) unless
a start node is given. Localized submaps join their node in memory, so later submaps of the
second exploration can be recognised against them too; the saved map is never modified.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from colonslam import __version__
from colonslam.errors import MapError
from colonslam.io.atomic import atomic_write_text
from colonslam.io.model import Sequence
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import Decision, TopologicalMap, replay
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
             config: SLAMConfig | None = None, start_node: int | None = None,
             on_decision: Callable[[Decision], None] | None = None) -> ReuseResult:
    config = config or SLAMConfig()
    check_map_matches_sequence(tmap, map_sequence, map_sequence.root)
    if start_node is not None and not 0 <= start_node < len(tmap.nodes):
        raise MapError(None, f"start node {start_node} is not in the map (it has {len(tmap.nodes)} nodes)")
    working = replay(tmap.decisions, config=tmap.config)
    engine = ColonSLAM(config, scorer, matcher, tmap=working)
    for members in working.nodes:
        for s in members:
            keyframes, descriptors = engine.admit(map_sequence[s])
            engine.remember(s, keyframes, descriptors)
    result = ReuseResult([], config=engine.recorded_config())
    position = start_node
    failures = 0
    lost = start_node is None
    for submap in query.submaps:
        start = time.perf_counter()
        key = query_key(submap.id)
        keyframes, descriptors = engine.admit(submap)
        hops = None if (position is None or not config.prior) else config.m + failures
        window, lg_order = engine.search_window(position if position is not None else 0, hops)
        found = engine.search(key, keyframes, descriptors, window, lg_order)
        if found.node is None:
            failures += 1
            if failures > config.lost_after and not lost:
                lost = True
                result.lost_events += 1
            decision = Decision(submap=submap.id, node=None, new_node=False, trigger="none",
                                score_l=found.score_l, lg_matches=found.lg_matches, window=window,
                                candidates=found.candidates, previous_position=position, adds_edge=False)
        else:
            adds_edge = not lost and position is not None
            decision = Decision(submap=submap.id, node=found.node, new_node=False, trigger=found.trigger,
                                score_l=found.score_l, lg_matches=found.lg_matches, window=window,
                                candidates=found.candidates, previous_position=position, adds_edge=adds_edge)
            working.add_submap(found.node, key)
            engine.remember(key, keyframes, descriptors)
            if adds_edge and found.node != position and not working.graph.has_edge(position, found.node):
                working.add_edge(position, found.node)
                result.edges_added.append((min(position, found.node), max(position, found.node)))
            position, failures, lost = found.node, 0, False
        decision.elapsed_ms = (time.perf_counter() - start) * 1000.0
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
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MapError(path, "localization file does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MapError(path, f"cannot read localization ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != LOCALIZATION_FORMAT:
        raise MapError(path, f"not a ColonSLAM localization file (expected format {LOCALIZATION_FORMAT!r})")
    if data.get("version") != LOCALIZATION_VERSION:
        raise MapError(path, f"localization version {data.get('version')!r} is not supported")
    try:
        return data, [Decision.from_dict(d) for d in data["decisions"]]
    except (KeyError, TypeError) as exc:
        raise MapError(path, f"malformed localization ({exc})") from None
