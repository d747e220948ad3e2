"""What a node's registration is: one similarity transform per member submap into the node's frame.

Each submap of a monocular multi-map SLAM has its own frame and scale, so a node (one place of the
colon) is a pile of unrelated clouds until its submaps are placed in one frame. The node frame is
the frame of its reference submap (its first); every other member carries the Sim(3) that maps its
points there, or stays in its own frame with ``registered=False`` and the reason in ``note``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SubmapPlacement:
    """x_node = scale * rotation @ x_submap + translation, with how well the estimate is supported.

    ``inliers`` counts the 3D-3D correspondences the robust estimate kept; ``residual`` is their
    median alignment error divided by the extent of the submap matched against (so 0.02 means 2 %
    of the place's size, comparable across submaps of any monocular scale). Both stay 0 for the
    reference and for a submap not registered, whose ``note`` says why. ``via`` is the member whose
    frame the estimate was made against when it did not match the reference directly (the
    transform stored is always the composed one, into the reference's frame).
    """

    submap: int
    registered: bool
    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inliers: int = 0
    residual: float = 0.0
    note: str = ""
    via: int | None = None

    def __post_init__(self) -> None:
        self.scale = float(self.scale)
        self.rotation = np.asarray(self.rotation, np.float64).reshape(3, 3)
        self.translation = np.asarray(self.translation, np.float64).reshape(3)
        self.inliers = int(self.inliers)
        self.residual = float(self.residual)

    @classmethod
    def identity(cls, submap: int, note: str, registered: bool = False) -> SubmapPlacement:
        """A submap left in its own frame (or the reference itself, ``registered=True``)."""
        return cls(submap=submap, registered=registered, note=note)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Points of this submap (N x 3) in the node frame; an unregistered submap's come back as they are."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        return self.scale * points @ self.rotation.T + self.translation

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous form [[s R, t], [0, 1]]."""
        out = np.eye(4)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.translation
        return out

    def to_dict(self) -> dict:
        return {"submap": self.submap, "registered": self.registered, "scale": self.scale,
                "rotation": self.rotation.tolist(), "translation": self.translation.tolist(),
                "inliers": self.inliers, "residual": self.residual, "note": self.note, "via": self.via}


@dataclass
class NodeRegistration:
    """The placements of one node's submaps; ``members`` is what they were computed for (a node whose
    members change is registered again, one whose members are the same is reused)."""

    node: int
    reference: int
    members: list[int]
    placements: dict[int, SubmapPlacement]

    def placement(self, submap: int) -> SubmapPlacement:
        """The submap's placement; a submap the registration does not know stays in its own frame."""
        found = self.placements.get(submap)
        return found if found is not None else SubmapPlacement.identity(submap, "not part of this registration")

    @property
    def registered(self) -> list[int]:
        """Members placed in the node frame (the reference included), in member order."""
        return [s for s in self.members if self.placement(s).registered]

    def to_dict(self) -> dict:
        return {"node": self.node, "reference": self.reference, "members": list(self.members),
                "submaps": [self.placement(s).to_dict() for s in self.members]}


def compose(outer: SubmapPlacement, inner: SubmapPlacement) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale, rotation, translation) of ``outer`` after ``inner``: x -> outer(inner(x))."""
    scale = outer.scale * inner.scale
    rotation = outer.rotation @ inner.rotation
    translation = outer.scale * outer.rotation @ inner.translation + outer.translation
    return scale, rotation, translation


def for_members(registrations: dict[int, NodeRegistration], members: list[int]) -> NodeRegistration | None:
    """The registration computed for exactly these members (in this order), or None: a node whose
    members changed since (a replay step, a correction) has none until it is registered again."""
    for registration in registrations.values():
        if list(registration.members) == list(members):
            return registration
    return None
