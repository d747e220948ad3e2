"""``colonslam snapshot MAP --out map.html``: the map as one self-contained file, to share.

The file opens in any browser from disk, with no Python, no server and no network (its content
security policy forbids loading anything): the graph as the explorer lays it out, node colours
by correctness, and for the node clicked its facts and its submaps' keyframe thumbnails. All the
data sits in the file as JSON; thumbnails are small JPEGs, shrunk until the file fits its size
budget. It holds patient images: share it as you would share them.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from colonslam.errors import ConfigError
from colonslam.io.atomic import atomic_write_text
from colonslam.topo.map import replay
from colonslam_explorer import facts as texts
from colonslam_explorer import state
from colonslam_explorer.data import ExplorerData
from colonslam_explorer.layout import AnchoredLayout, node_layout
from colonslam_explorer.thumbs import ThumbnailCache, sample_keyframes

PLACEHOLDER = "__SNAPSHOT_DATA__"
# (thumbnails per submap, width px, JPEG quality), from the most to the least detailed
LADDER = [(4, 128, 75), (4, 96, 70), (3, 96, 65), (2, 80, 60), (1, 64, 55), (1, 48, 50), (0, 0, 0)]


@dataclass(frozen=True)
class SnapshotReport:
    path: Path
    size_bytes: int
    budget_bytes: int
    nodes: int
    submaps: int
    thumbnails: int
    thumb_width: int

    def line(self) -> str:
        return (f"{self.nodes} nodes, {self.submaps} submaps, {self.thumbnails} thumbnails at "
                f"{self.thumb_width} px -> {self.path} ({self.size_bytes / 1e6:.2f} MB of a "
                f"{self.budget_bytes / 1e6:.1f} MB budget)")


def jpeg_uri(image: np.ndarray, width: int, quality: int) -> str:
    h, w = image.shape[:2]
    if w > width:
        image = cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    ok, encoded = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(encoded.tobytes()).decode("ascii")


def snapshot_document(data: ExplorerData, per_submap: int, width: int, quality: int,
                      thumbs: ThumbnailCache | None = None) -> dict:
    """Plain data for the page: positions in the plane, colours, facts, thumbnails."""
    tmap, sequence = data.tmap, data.sequence
    thumbs = thumbs or ThumbnailCache(width=max(width, 64))
    base = replay(tmap.decisions)
    positions = AnchoredLayout.of(base.nodes, node_layout(len(base.nodes), base.edges)).positions(tmap.nodes)
    view = state.replay_view(tmap.decisions, None, tmap.corrections)
    evaluation = state.evaluate_view(view.nodes, data.labels)
    outcome = None if evaluation is None else evaluation.outcome
    nodes = []
    for n, members in enumerate(view.nodes):
        status = state.node_status(members, outcome)
        nodes.append({"id": n, "x": round(float(positions[n][0]), 3), "y": round(float(positions[n][1]), 3),
                      "r": round(state.node_radius(len(members)), 3), "color": state.STATUS_COLORS[status],
                      "status": state.STATUS_TEXT[status], "submaps": members})
    reasons = {s: why for m in view.nodes for s, why in texts.outcome_reasons(m, data.labels).items()}
    facts = texts.node_facts([s for m in view.nodes for s in m], data.decision_of, sequence, outcome, tmap.corrections,
                             reasons)
    submaps = {}
    for f in facts:
        status = state.submap_status(outcome, f.submap)
        color = state.STATUS_COLORS[status]  # no frustums to match here: the bar says correctness only
        shown = sample_keyframes(sequence[f.submap], per_submap) if per_submap else []
        time = (f"{texts.clock(f.time_span[0])}–{texts.clock(f.time_span[1])}" if f.time_span else "–")
        submaps[str(f.submap)] = {
            "name": f.name, "frames": f"{f.frames[0]}–{f.frames[1]}", "time": time, "how": f.how.replace("**", ""),
            "result": state.OUTCOME_TEXT.get(f.outcome or "", "unlabelled") + (f": {f.reason}" if f.reason else ""),
            "color": color,
            "thumbs": [jpeg_uri(thumbs.get(kf), width, quality) for kf in shown]}
    facts_lines = texts.map_facts_markdown(texts.map_facts(view, evaluation, len(tmap.decisions),
                                                           len(tmap.corrections)))
    false_nodes = state.nodes_with_false_localizations(view.nodes, outcome)
    selected = max(false_nodes or range(len(view.nodes)), key=lambda n: (len(view.nodes[n]), -n)) if view.nodes else None
    legend_rows = [state.CORRECT, state.FALSE, state.MISSED] if outcome else [state.UNLABELLED]
    return {"title": sequence.name,
            "made": f"snapshot of {len(view.nodes)} nodes, made {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC"
                    + (f"; correctness from {data.labels_source.name}" if data.labels_source else ""),
            "facts": [line.replace("**", "").replace("_", "").replace("`", "").strip()
                      for line in facts_lines.split("  \n")],
            "legend": [[state.STATUS_COLORS[s], state.STATUS_TEXT[s]] for s in legend_rows],
            "nodes": nodes, "edges": [list(e) for e in view.edges], "submaps": submaps, "selected": selected}


def render(document: dict) -> str:
    template = resources.files("colonslam_explorer").joinpath("snapshot_template.html").read_text(encoding="utf-8")
    payload = json.dumps(document, separators=(",", ":"), ensure_ascii=True)
    payload = payload.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")  # stays inert HTML
    return template.replace(PLACEHOLDER, payload)


def write_snapshot(data: ExplorerData, out: str | Path, budget_bytes: int, per_submap: int = 4) -> SnapshotReport:
    """Write the most detailed page that fits ``budget_bytes`` (thumbnails shrink, then go)."""
    out = Path(out)
    thumbs = ThumbnailCache(width=128)
    ladder = [(min(k, per_submap), w, q) for k, w, q in LADDER]
    for k, width, quality in dict.fromkeys(ladder):
        document = snapshot_document(data, k, width, quality, thumbs)
        html = render(document)
        if len(html.encode("utf-8")) <= budget_bytes or k == 0:
            break
    size = len(html.encode("utf-8"))
    if size > budget_bytes:
        raise ConfigError(None, f"even without thumbnails the snapshot takes {size / 1e6:.2f} MB, over the "
                                f"--max-mb budget of {budget_bytes / 1e6:.1f} MB")
    atomic_write_text(out, html)
    count = sum(len(s["thumbs"]) for s in document["submaps"].values())
    return SnapshotReport(out, size, budget_bytes, len(document["nodes"]), len(document["submaps"]), count,
                          width if k else 0)
