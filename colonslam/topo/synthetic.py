"""A small sequence and a plausible map of it, written without running SLAM.

Data for the explorer's tests and benchmark (``bench/explorer.py``) and for tests of what reads a
map folder; part of the engine so that benchmarks and tools import it like any other module. Not a
simulator (``colonslam simulate`` is): it writes just what the explorer reads. Each submap is a
short tube segment seen by a camera moving along it, in its own random frame and scale; places are
visited on the way in and some again on the way out; the map localizes most revisits, misses some
(FN) and merges a few wrongly (FP), so every colour and filter has something to show.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from colonslam.io.images import write_image
from colonslam.io.model import Camera, CovisibilityLabels, Keyframe, Sequence, Submap
from colonslam.io.sequence import write_sequence_metadata
from colonslam.topo.map import Decision, TopologicalMap, save_map
from colonslam.topo.rules import search_window

CAMERA = Camera(model="pinhole", width=128, height=96, fx=60.0, fy=60.0, cx=64.0, cy=48.0)


def visit_order(num_submaps: int, rng: np.random.Generator) -> list[int]:
    """Place of each submap: new places on the way in, then a way out that revisits most."""
    inward = max(1, int(round(num_submaps * 0.6)))
    places = list(range(inward))
    while len(places) < num_submaps:
        back = inward - 1 - (len(places) - inward) * inward // max(1, num_submaps - inward)
        places.append(int(back) if rng.random() < 0.85 else len(set(places)))
    return places[:num_submaps]


def _texture(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    base = np.array([205, 115, 105]) + rng.normal(0, 10, size=3)
    coarse = base + rng.normal(0, 14, size=(6, 8, 1)) * np.array([1.0, 0.8, 0.8])
    image = cv2.resize(coarse.astype(np.float32), (size[1], size[0]), interpolation=cv2.INTER_CUBIC)
    for _ in range(3):  # darker vessels, different per place, so revisits look alike
        pts = (rng.uniform(0, 1, (4, 2)) * [size[1], size[0]]).astype(np.int32)
        cv2.polylines(image, [pts], False, (150, 50, 60), 1, cv2.LINE_AA)
    yy, xx = np.mgrid[:size[0], :size[1]]
    r = np.hypot((yy - size[0] / 2) / size[0], (xx - size[1] / 2) / size[1])
    image *= np.clip(1.25 - 1.6 * r, 0.15, 1.0)[..., None]  # dark lumen ring / vignetting
    return np.clip(image, 0, 255).astype(np.uint8)


def _rigid(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    pose = np.eye(4)
    pose[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    pose[:3, 3] = rng.normal(scale=5.0, size=3)
    return pose


def write_synthetic_sequence(root: str | Path, num_submaps: int, seed: int, keyframes: int = 5,
                             points: int = 300, with_geometry: bool = True) -> tuple[Sequence, list[int]]:
    """Write a sequence folder; returns (sequence as written, place of each submap)."""
    rng = np.random.default_rng(seed)
    root = Path(root)
    places = visit_order(num_submaps, rng)
    place_rng = {p: np.random.default_rng([seed, p]) for p in set(places)}
    textures = {p: _texture(place_rng[p], (CAMERA.height, CAMERA.width)) for p in set(places)}
    submaps, frame = [], 0
    for s, place in enumerate(places):
        name = f"{s:03d}"
        folder = root / name / "KeyFrames"
        T_world_submap, scale = _rigid(rng), float(np.exp(rng.normal(0, 1.0)))  # own frame and scale
        kfs = []
        for k in range(keyframes):
            frame += int(rng.integers(3, 9))
            image = np.clip(textures[place].astype(int) + rng.normal(0, 6, textures[place].shape), 0, 255)
            path = folder / f"f_{frame:07d}.png"
            write_image(path, image.astype(np.uint8))
            pose = None
            if with_geometry:
                cam = np.eye(4)  # camera on the tube axis (z), looking along it, slightly turning
                angle = rng.normal(0, 0.08)
                cam[:3, :3] = cv2.Rodrigues(np.array([0.0, angle, 0.0]))[0]
                cam[:3, 3] = [0, 0, 0.25 * k]
                pose = T_world_submap @ cam
                pose[:3, 3] = pose[:3, 3] * scale
            kfs.append(Keyframe(image_path=path, frame=frame, timestamp=frame / 25.0, pose=pose))
        submap = Submap(id=s, name=name, keyframes=kfs, path=root / name)
        if with_geometry and points:
            theta = rng.uniform(0, 2 * np.pi, points)
            z = rng.uniform(0.3, 0.25 * keyframes + 1.5, points)
            radius = 1.0 + 0.12 * np.sin(3 * z) + rng.normal(0, 0.03, points)
            tube = np.stack([radius * np.cos(theta), radius * np.sin(theta), z, np.ones(points)], axis=1)
            world = (T_world_submap @ tube.T).T[:, :3] * scale
            submap.points = world.astype(np.float32)
            u = ((theta / (2 * np.pi)) * (CAMERA.width - 1)).astype(int)
            v = ((z / z.max()) * (CAMERA.height - 1)).astype(int)
            submap.colors = textures[place][v, u]
        submaps.append(submap)
    labels = CovisibilityLabels([[s for s, p in enumerate(places) if p == place]
                                 for place in sorted(set(places), key=places.index)])
    sequence = Sequence(name=root.name, root=root, submaps=submaps, camera=CAMERA if with_geometry else None,
                        fps=25.0, source="explorer synthetic data", labels=labels)
    write_sequence_metadata(sequence, root)
    return sequence, places


def synthetic_decisions(places: list[int], seed: int, p_miss: float = 0.2, p_false: float = 0.05) -> list[Decision]:
    """Decisions of an imperfect localizer: most revisits found, some missed, a few wrong."""
    rng = np.random.default_rng([seed, 1])
    tmap, decisions, node_of_place = TopologicalMap(), [], {}
    for s, place in enumerate(places):
        known = node_of_place.get(place)
        previous = tmap.position
        roll = rng.random()
        wrong = [n for n in range(len(tmap.nodes)) if n != known]
        if s == 0:
            d = Decision(submap=s, node=0, new_node=True, trigger="first")
        elif s > 2 and roll < p_false:
            d = Decision(submap=s, node=int(rng.choice(wrong)), new_node=False, trigger="network",
                         score_l=float(rng.uniform(0.95, 0.97)), lg_matches=int(rng.integers(5, 60)),
                         previous_position=previous)
        elif known is not None and roll < p_false + (1 - p_false) * (1 - p_miss):
            lg = rng.random() < 0.5
            d = Decision(submap=s, node=known, new_node=False, trigger="lightglue" if lg else "network",
                         score_l=float(rng.uniform(0.95, 0.999)), lg_matches=int(rng.integers(101, 400)) if lg
                         else int(rng.integers(10, 99)), previous_position=previous)
        else:
            d = Decision(submap=s, node=len(tmap.nodes), new_node=True, trigger="none",
                         score_l=float(rng.uniform(0.2, 0.9)), lg_matches=int(rng.integers(0, 90)),
                         previous_position=previous)
        d.window = search_window(tmap, previous, 5).nodes
        tmap.apply(d)
        decisions.append(d)
        if d.new_node:  # a wrongly merged submap does not make its node the place's node
            node_of_place.setdefault(place, d.node)
    return decisions


def places_from_labels(labels: CovisibilityLabels, num_submaps: int) -> list[int]:
    """Place of each submap from ground truth (a submap on no line is a place of its own)."""
    return [p if (p := labels.place_of(s)) is not None else len(labels.places) + s for s in range(num_submaps)]


def write_synthetic_map(map_dir: str | Path, sequence_root: str | Path, places: list[int], seed: int) -> TopologicalMap:
    tmap = TopologicalMap(config={"source": "explorer synthetic decisions", "seed": seed},
                          sequence_root=Path(sequence_root))
    for decision in synthetic_decisions(places, seed):
        tmap.apply(decision)
    save_map(tmap, map_dir)
    return tmap


def write_synthetic_dataset(folder: str | Path, num_submaps: int, seed: int, **kwargs) -> Path:
    """``folder/sequence`` and ``folder/map``; returns the map folder."""
    folder = Path(folder)
    _, places = write_synthetic_sequence(folder / "sequence", num_submaps, seed, **kwargs)
    write_synthetic_map(folder / "map", folder / "sequence", places, seed)
    return folder / "map"
