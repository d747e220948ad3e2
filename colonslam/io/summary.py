"""``colonslam info``: what a sequence folder holds, at a glance."""

from __future__ import annotations

from dataclasses import dataclass

from colonslam.io.model import Sequence


@dataclass
class SequenceSummary:
    name: str
    num_submaps: int
    num_keyframes: int
    keyframes_per_submap: list[int]
    submaps_with_poses: int
    submaps_with_points: int
    num_points: int
    has_camera: bool
    has_labels: bool
    revisited_places: list[list[int]]


def summarize(sequence: Sequence) -> SequenceSummary:
    return SequenceSummary(
        name=sequence.name, num_submaps=len(sequence), num_keyframes=sequence.num_keyframes,
        keyframes_per_submap=[len(s.keyframes) for s in sequence.submaps],
        submaps_with_poses=sum(s.has_poses for s in sequence.submaps),
        submaps_with_points=sum(s.has_points for s in sequence.submaps),
        num_points=sum(len(s.points) for s in sequence.submaps if s.points is not None),
        has_camera=sequence.camera is not None, has_labels=sequence.labels is not None,
        revisited_places=sequence.labels.revisited_places() if sequence.labels else [])


def format_summary(sequence: Sequence) -> str:
    s = summarize(sequence)
    lines = [f"sequence   {s.name}  ({sequence.root})",
             f"submaps    {s.num_submaps}",
             f"keyframes  {s.num_keyframes}  (per submap: min {min(s.keyframes_per_submap)}, "
             f"median {sorted(s.keyframes_per_submap)[len(s.keyframes_per_submap) // 2]}, "
             f"max {max(s.keyframes_per_submap)})",
             f"poses      {s.submaps_with_poses}/{s.num_submaps} submaps",
             f"points     {s.submaps_with_points}/{s.num_submaps} submaps, {s.num_points} points",
             f"camera     {sequence.camera.model + f' {sequence.camera.width}x{sequence.camera.height}' if sequence.camera else 'absent'}",
             f"labels     {'present' if s.has_labels else 'absent'}"]
    if s.has_labels:
        lines.append(f"places with more than one submap: {len(s.revisited_places)}"
                     + (": " + ", ".join("-".join(map(str, p)) for p in s.revisited_places)
                        if s.revisited_places else ""))
    lines.append("")
    lines.append(f"{'id':>4}  {'submap':<12} {'keyframes':>9}  {'frames':<17} poses points")
    for submap in sequence.submaps:
        first, last = submap.frame_range
        lines.append(f"{submap.id:>4}  {submap.name:<12} {len(submap.keyframes):>9}  {f'{first}-{last}':<17} "
                     f"{'yes' if submap.has_poses else 'no':<5} "
                     f"{len(submap.points) if submap.points is not None else '-'}")
    return "\n".join(lines)
