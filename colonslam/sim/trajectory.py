"""The endoscopist: fast insertion to the cecum, slow withdrawal with back-and-forth, re-insertions.

The plan is a chain of *stretches* (the scope moves gently: the metric SLAM tracks) separated by
*gaps* (something makes tracking fail: fast motion, a twist of the scope, wall contact, fluid on
the lens). During withdrawal a gap may push the scope back in a little (a local revisit) and once
or twice the endoscopist re-inserts to a place inspected minutes before (a long-term revisit).
Throughout, the scope looks up the lumen (towards the cecum), with jitter, roll, and now and then
a turn to inspect the wall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonslam.sim.anatomy import Centreline
from colonslam.sim.config import TrajectoryConfig
from colonslam.sim.geometry import look_rotation, make_pose, rotation_about, smooth_polyline

LOSS_CAUSES = ("fast_motion", "scope_twist", "wall_contact", "fluid_on_lens")


@dataclass
class Stretch:
    start_s: float
    end_s: float
    seconds: float
    phase: str  # "insertion" | "withdrawal" | "reinsertion"


@dataclass
class Gap:
    seconds: float
    cause: str
    kind: str  # "insertion" | "withdrawal" | "local_revisit" | "long_term_revisit"


@dataclass
class Trajectory:
    fps: float
    t: np.ndarray  # (F,) seconds
    s: np.ndarray  # (F,) centreline position of the camera
    poses: np.ndarray  # (F, 4, 4) T_world_cam
    stretch: np.ndarray  # (F,) index of the planned stretch, -1 in gaps
    cause: list[str | None]  # per frame: why tracking is impossible (None while it can track)
    phase: list[str]  # per frame: insertion | withdrawal | reinsertion
    stretches: list[Stretch]
    gaps: list[Gap]

    @property
    def num_frames(self) -> int:
        return len(self.t)


def _smooth_noise(rng: np.random.Generator, t: np.ndarray, amplitude: float, periods: tuple[float, float],
                  terms: int = 3) -> np.ndarray:
    out = np.zeros_like(t)
    for _ in range(terms):
        out += np.sin(2 * np.pi * t / rng.uniform(*periods) + rng.uniform(0, 2 * np.pi))
    return amplitude * out / np.sqrt(terms / 2)


def plan(config: TrajectoryConfig, length: float, rng: np.random.Generator, deepest: float) -> tuple[list[Stretch], list[Gap]]:
    n = config.num_submaps
    n_ins = max(1, int(round(n * config.insertion_fraction)))
    n_wd = max(1, n - n_ins)
    s_min, s_max = config.start_mm, deepest
    stretches: list[Stretch] = []
    gaps: list[Gap] = []
    span = (s_max - s_min - 60.0) / n_ins
    s = s_min
    for k in range(n_ins):
        start = s_min + (k + rng.uniform(0.05, 0.5)) * span
        if k:
            speed = rng.uniform(*config.insertion_speed_mm_s)
            gaps.append(Gap(max((start - s) / speed, 0.5), str(rng.choice(["fast_motion", "wall_contact", "scope_twist"])),
                            "insertion"))
        seconds = rng.uniform(*config.submap_seconds)
        end = min(start + 0.3 * rng.uniform(*config.insertion_speed_mm_s) * seconds, s_max - 5.0)
        stretches.append(Stretch(start, end, seconds, "insertion"))
        s = end
    speed = rng.uniform(*config.insertion_speed_mm_s)
    gaps.append(Gap(max((s_max - s) / speed, 1.0) + rng.uniform(2.0, 6.0), "wall_contact", "insertion"))

    # Withdrawal: displacements per stretch and per gap, then scaled so the scope ends at s_min.
    revisit_at = sorted(rng.choice(np.arange(max(2, n_wd // 3), max(3, n_wd - 2)),
                                   size=min(config.long_term_revisits, max(n_wd - 4, 0)), replace=False)) \
        if config.long_term_revisits and n_wd >= 5 else []
    moves, kinds, durations = [], [], []
    for k in range(n_wd):
        seconds = rng.uniform(*config.submap_seconds)
        durations.append(seconds)
        moves.append(-rng.uniform(*config.withdrawal_speed_mm_s) * seconds)
        kinds.append("stretch")
        if k == n_wd - 1:
            break
        if k + 1 in revisit_at:
            moves.append(rng.uniform(*config.long_term_revisit_mm))
            kinds.append("long_term_revisit")
        elif rng.random() < config.local_revisit_probability:
            moves.append(rng.uniform(*config.local_revisit_mm))
            kinds.append("local_revisit")
        else:
            moves.append(-rng.uniform(2.0, 12.0))
            kinds.append("withdrawal")
    moves = np.asarray(moves)
    back = moves < 0
    need = (s_min - s_max) - moves[~back].sum()
    moves[back] *= need / moves[back].sum()
    position = s_max
    d = iter(durations)
    for move, kind in zip(moves, kinds):
        target = float(np.clip(position + move, s_min, s_max))
        if kind == "stretch":
            stretches.append(Stretch(position, target, next(d), "reinsertion" if gaps[-1].kind == "long_term_revisit"
                                     else "withdrawal"))
        else:
            speed = rng.uniform(*config.insertion_speed_mm_s) if move > 0 else 10.0
            seconds = max(abs(target - position) / speed, rng.uniform(*config.withdrawal_gap_seconds))
            cause = str(rng.choice(LOSS_CAUSES, p=[0.3, 0.2, 0.3, 0.2]))
            if kind == "long_term_revisit":
                cause = "fast_motion"
            gaps.append(Gap(seconds, cause, kind))
        position = target
    return stretches, gaps


def _stretch_s(rng: np.random.Generator, stretch: Stretch, t: np.ndarray) -> np.ndarray:
    u = t / stretch.seconds
    base = stretch.start_s + (stretch.end_s - stretch.start_s) * (3 * u ** 2 - 2 * u ** 3 + u) / 2
    amp = rng.uniform(1.0, 6.0)
    wobble = amp * np.sin(2 * np.pi * t / rng.uniform(2.5, 5.0) + rng.uniform(0, 2 * np.pi))
    return base + wobble * np.sin(np.pi * u)  # back-and-forth inside the stretch, anchored at both ends


def build_trajectory(config: TrajectoryConfig, line: Centreline, rng: np.random.Generator,
                     deepest: float | None = None) -> Trajectory:
    deepest = deepest if deepest is not None else line.length - 30.0
    if config.explore_to_mm is not None:
        deepest = min(deepest, config.explore_to_mm)
    stretches, gaps = plan(config, line.length, rng, deepest)
    fps = config.fps
    s_parts, stretch_ids, causes, phases = [], [], [], []
    for k, stretch in enumerate(stretches):
        n = max(int(round(stretch.seconds * fps)), 2)
        t = np.arange(n) / fps
        s_parts.append(_stretch_s(rng, stretch, t))
        stretch_ids += [k] * n
        causes += [None] * n
        phases += [stretch.phase] * n
        if k < len(gaps):
            gap = gaps[k]
            m = max(int(round(gap.seconds * fps)), 3)
            nxt = stretches[k + 1].start_s if k + 1 < len(stretches) else s_parts[-1][-1]
            u = (np.arange(1, m + 1) / (m + 1))
            s_parts.append(s_parts[-1][-1] + (nxt - s_parts[-1][-1]) * (3 * u ** 2 - 2 * u ** 3))
            stretch_ids += [-1] * m
            causes += [gap.cause] * m
            phases += ["insertion" if gap.kind == "insertion" else
                       ("reinsertion" if gap.kind == "long_term_revisit" else "withdrawal")] * m
    s = np.concatenate(s_parts)
    s = np.clip(s, line.s[0] + 5.0, deepest)
    stretch_ids = np.asarray(stretch_ids)
    t = np.arange(len(s)) / fps
    poses = _camera_poses(config, line, rng, t, s, stretch_ids, causes)
    return Trajectory(fps=fps, t=t, s=s, poses=poses, stretch=stretch_ids, cause=causes, phase=phases,
                      stretches=stretches, gaps=gaps)


def _camera_poses(config: TrajectoryConfig, line: Centreline, rng: np.random.Generator, t: np.ndarray,
                  s: np.ndarray, stretch_ids: np.ndarray, causes: list) -> np.ndarray:
    n = len(t)
    offset_x = _smooth_noise(rng, t, 0.22, (3.0, 11.0))
    offset_y = _smooth_noise(rng, t, 0.22, (3.0, 11.0))
    yaw = np.radians(_smooth_noise(rng, t, 6.0, (1.5, 6.0)))
    pitch = np.radians(_smooth_noise(rng, t, 6.0, (1.5, 6.0)))
    roll = np.radians(_smooth_noise(rng, t, 35.0, (8.0, 30.0)))
    look = 35.0 + _smooth_noise(rng, t, 8.0, (4.0, 12.0))
    # wall inspections inside stretches and what breaks tracking inside gaps
    turn = np.zeros(n)
    turn_dir = np.zeros(n)
    for k in np.unique(stretch_ids[stretch_ids >= 0]):
        frames = np.flatnonzero(stretch_ids == k)
        if rng.random() < config.wall_look_probability and len(frames) > 4 * config.fps:
            c = rng.uniform(0.35, 0.65) * len(frames)
            width = rng.uniform(0.6, 1.1) * config.fps
            u = np.arange(len(frames)) - c
            turn[frames] = np.radians(rng.uniform(35, 60)) * np.exp(-(u / width) ** 2)
            turn_dir[frames] = rng.uniform(0, 2 * np.pi)
    wall_push = np.zeros(n)
    twist = np.zeros(n)
    gap_start = np.flatnonzero((stretch_ids[1:] == -1) & (stretch_ids[:-1] != -1)) + 1
    for g0 in gap_start:
        g1 = g0
        while g1 < n and stretch_ids[g1] == -1:
            g1 += 1
        u = np.linspace(0, np.pi, g1 - g0)
        if causes[g0] == "wall_contact":
            wall_push[g0:g1] = np.sin(u) ** 0.5
            turn_dir[g0:g1] = rng.uniform(0, 2 * np.pi)
        elif causes[g0] == "scope_twist":  # the twist persists after the gap
            angle = np.radians(rng.choice([-1, 1]) * rng.uniform(120, 200))
            twist[g0:g1] += angle * (1 - np.cos(u)) / 2
            twist[g1:] += angle
        elif causes[g0] == "fast_motion":
            turn[g0:g1] = np.radians(rng.uniform(40, 70)) * np.sin(u)
            turn_dir[g0:g1] = rng.uniform(0, 2 * np.pi)
    clearance = smooth_polyline(line.clearance[:, None], 12.0 / (line.s[1] - line.s[0]))[line.index(s), 0]
    positions, forwards, ups = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    for i in range(n):
        tangent, n1, n2 = line.frame(s[i])
        push = wall_push[i]
        ox = (1 - push) * offset_x[i] + push * 0.85 * np.cos(turn_dir[i])
        oy = (1 - push) * offset_y[i] + push * 0.85 * np.sin(turn_dir[i])
        positions[i] = line.point(s[i]) + clearance[i] * (ox * n1 + oy * n2)
        forward = line.point(min(s[i] + look[i], line.s[-1])) - positions[i]
        forward /= np.linalg.norm(forward)
        side = np.cos(turn_dir[i]) * n1 + np.sin(turn_dir[i]) * n2
        axis = np.cross(forward, side)
        tilt = turn[i] + push * np.radians(60)
        if np.linalg.norm(axis) > 1e-6 and tilt:
            forward = rotation_about(axis, tilt) @ forward
        forwards[i] = forward
        ups[i] = np.cos(roll[i] + twist[i]) * n1 + np.sin(roll[i] + twist[i]) * n2
    # the scope has inertia: no instant turns where the lumen bends
    sigma = 0.15 * config.fps
    positions = smooth_polyline(positions, 0.5 * sigma)
    forwards = smooth_polyline(forwards, sigma)
    ups = smooth_polyline(ups, sigma)
    poses = np.zeros((n, 4, 4))
    for i in range(n):
        rotation = look_rotation(forwards[i], ups[i])
        rotation = rotation @ rotation_about([0, 1, 0], yaw[i]) @ rotation_about([1, 0, 0], pitch[i])
        poses[i] = make_pose(rotation, positions[i])
    return poses
