"""Which frame a selected node's submaps are drawn in: the node frame (registered) or their own.

A node's registration (``colonslam.register``, ``MAP/registration.json``) places each member
submap in the frame of the node's reference submap by a similarity transform. It is valid for a
node only while the node has exactly the members it was computed for (a replay step or a
correction that changed them makes it stale); otherwise each submap is drawn in its own frame,
as it always was, and the panel says why in one line.
"""

from __future__ import annotations

from collections.abc import Sequence as Seq
from html import escape

import numpy as np

from colonslam.io.model import Submap
from colonslam.register.model import NodeRegistration, for_members
from colonslam_explorer.facts import swatch
from colonslam_explorer.layout import CLOUD_HALF_SIZE, node_frame_placements, placements, ring_radius
from colonslam_explorer.scene import SubmapView
from colonslam_explorer.state import NODE_FRAME, palette_color


def registration_for(registrations: dict[int, NodeRegistration] | None, members: list[int],
                     unreadable: str = "") -> tuple[NodeRegistration | None, str]:
    """The registration made for exactly these members, or None and the one-line reason."""
    if unreadable:
        return None, f"{unreadable}: each submap in its own frame"
    if not registrations:
        return None, "this map has no registration (registration.json): each submap in its own frame"
    if len(members) < 2:
        return None, ""
    found = for_members(registrations, members)  # the rule the PLY export follows too
    if found is not None:
        return found, ""
    registered = next((r for r in registrations.values() if r.reference == members[0]), None)
    if registered is None:
        return None, "this node is not in the map's registration: each submap in its own frame"
    return None, (f"this node now holds submaps {', '.join(map(str, members))}, its registration was made for "
                  f"{', '.join(map(str, registered.members))}: each submap in its own frame")


def registration_note(registration: NodeRegistration, members: list[int]) -> str:
    """What the node frame is and how well each submap was placed in it (HTML: one swatch per
    submap, in the colour its points have under "one colour per submap")."""
    rows = []
    for s in members:
        p = registration.placement(s)
        if s == registration.reference:
            how = "reference: the node frame is its frame"
        elif p.registered:
            via = f", via submap {p.via}" if p.via is not None else ""
            how = f"{p.inliers} inliers, residual {100 * p.residual:.1f} % of the place{via}"
        else:
            how = "<b>not registered</b>" + (f" ({escape(p.note, quote=False)})" if p.note else "") + ": in its own frame, beside"
        rows.append(f"<div>{swatch(palette_color(s))}submap {s}: {how}</div>")
    head = (f"<div><b>Node frame</b>: {len(registration.registered)} of {len(members)} submaps registered into "
            f"submap {registration.reference}'s frame</div>")
    return f"<div style='{NOTE_STYLE}'>{head}{''.join(rows)}</div>"


def plain_note(text: str) -> str:
    return f"<div style='{NOTE_STYLE};opacity:0.8'><i>{escape(text, quote=False)}</i></div>" if text else ""


NOTE_STYLE = "font-size:0.8em;line-height:1.5em;padding:0 0.5em"



def submap_views(submaps: Seq[Submap], statuses: list[str], anchor: np.ndarray, frame: str,
                 registration: NodeRegistration | None, why: str) -> tuple[list[SubmapView], float, str]:
    """Each submap's place in the detail, the radius the detail takes, and the frame's note.

    In the node frame (when the node is registered and the tab wants it) the registered submaps
    share one frame in the middle, the unregistered ones sit around them in their own; otherwise
    every submap is in its own frame on a ring, as before registration existed.
    """
    geometry = [(s.points if s.has_points else None, [kf.pose for kf in s.keyframes] if s.has_poses else [])
                for s in submaps]
    members = [s.id for s in submaps]
    if frame == NODE_FRAME and registration is not None:
        transforms = []
        for s in members:
            p = registration.placement(s)
            transforms.append((p.scale, p.rotation, p.translation) if p.registered else None)
        places, extent = node_frame_placements(geometry, transforms, anchor)
        views = []
        for sub, status, place, t in zip(submaps, statuses, places, transforms):
            note = ("reference" if sub.id == registration.reference else "") if t is not None else "not registered"
            views.append(SubmapView(sub, status, place, note=note, joined=t is not None))
        return views, extent, registration_note(registration, members)
    places = placements(geometry, anchor)
    views = [SubmapView(s, status, p) for s, status, p in zip(submaps, statuses, places)]
    if registration is not None:
        why = "each submap in its own frame (choose the node frame above to see them registered)"
    return views, ring_radius(len(members)) + CLOUD_HALF_SIZE, plain_note(why)
