"""Re-derive a simulated sequence's ground truth without rendering it again.

The labels depend only on geometry (which wall each keyframe saw), and the simulation is
deterministic per seed, so replaying the trajectory and ray-casting each keyframe's view gives the
same cells the simulator computed while rendering, at a fraction of the cost (no shading, no
images written). This is how a sequence simulated with other ground-truth settings, or by an
earlier version, gets the current labels: `colonslam relabel SEQUENCE`.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from colonslam.config import apply_overrides, to_dict
from colonslam.errors import ColonSLAMError, SequenceError
from colonslam.io.atomic import atomic_write_text
from colonslam.io.jsonfile import read_json
from colonslam.io.labels import write_sequence_labels
from colonslam.sim.config import GroundTruthConfig, SimulationConfig
from colonslam.sim.geometry import FisheyeCamera
from colonslam.sim.groundtruth import (
    GROUND_TRUTH_DIR,
    LabelStatistics,
    derive_places,
    observed_cells,
    write_places,
)
from colonslam.sim.mesh import Deformation
from colonslam.sim.render import Renderer
from colonslam.sim.simulate import (
    World,
    plan_exploration,
    procedural_world,
    stream,
    submap_scene,
)

PROCEDURAL = "procedural colon"


def recorded_simulation(root: Path) -> tuple[SimulationConfig, int, str]:
    """The configuration, seed and world a sequence was simulated with (ground_truth/simulation.json)."""
    path = root / GROUND_TRUTH_DIR / "simulation.json"
    data = read_json(path, SequenceError, what="simulation record",
                     missing="not a simulated sequence (only `colonslam simulate` writes this file)")
    try:
        recorded = {k: v for k, v in data["config"].items() if k != "ground_truth"}  # replaced anyway
        config = apply_overrides(SimulationConfig(), recorded, source=path)
        return config, int(data["seed"]), str(data["world"])
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise SequenceError(path, f"unreadable simulation record ({exc})") from None


def recorded_world(root: str | Path, mesh: list[str] | None, centerline: str | None) -> World | None:
    """The CT world a sequence was simulated in, rebuilt from ``mesh`` and ``centerline`` with the
    recorded settings and seed; None (the procedural colon) when neither is given."""
    if not mesh and not centerline:
        return None
    from colonslam.sim.sequences import load_world

    config, seed, _ = recorded_simulation(Path(root))
    return load_world(config, seed, mesh, centerline)


def relabel_sequence(root: str | Path, ground_truth: GroundTruthConfig | None = None, world: World | None = None,
                     log: Callable[[str], None] | None = None) -> LabelStatistics:
    """Rewrite labels.txt, covisible_pairs.csv and the ground-truth covisibility of a simulated sequence in place.

    ``ground_truth``: the settings to label with (default: this version's). A CT-mesh sequence needs
    its ``world`` (the mesh is not copied into the sequence). Files are replaced atomically, labels
    last, so an interrupted run leaves the old labels or the new ones.
    """
    root = Path(root)
    log = log or (lambda _: None)
    config, seed, source = recorded_simulation(root)
    gt = ground_truth or GroundTruthConfig()
    config = dataclasses.replace(config, ground_truth=gt)
    if world is None:
        if source != PROCEDURAL:
            raise SequenceError(root, f"simulated in {source!r}: pass the same --mesh and --centerline to relabel it")
        world = procedural_world(config, seed)
    trajectory, _, plans, _ = plan_exploration(config, world, seed)
    truth_path = root / GROUND_TRUTH_DIR / "keyframes.json"
    recorded = read_json(truth_path, SequenceError, what="ground-truth file")
    try:
        frames = [[k["frame"] for k in recorded if k["submap"] == sid] for sid in range(len(plans))]
    except (ValueError, KeyError, TypeError) as exc:
        raise SequenceError(truth_path, f"unreadable ground-truth keyframes ({exc})") from None
    if len(recorded) != sum(len(p.frames) for p in plans) or any(
            list(map(int, p.frames)) != f for p, f in zip(plans, frames)):
        raise SequenceError(root, "this ColonSLAM replays a different exploration for the recorded seed and settings "
                                  "(simulated by another version): simulate the sequence again")
    camera = FisheyeCamera.from_fov(config.render.width, config.render.height, config.render.fov_deg)
    renderer = Renderer(camera, config.render)
    deformation = Deformation.random(stream(seed, "deformation"), config.appearance.deformation_mm,
                                     config.appearance.insufflation)
    cells, spans, camera_s = [], [], []
    for sid, plan in enumerate(plans):
        scene, _ = submap_scene(world, trajectory, plan.frames, config.render, deformation)
        for f in plan.frames:
            s, theta, range_mm = renderer.geometry(scene, trajectory.poses[f])
            cells.append(observed_cells(s, theta, range_mm, gt))
        s_cam = trajectory.s[plan.frames]
        spans.append((float(trajectory.t[plan.frames[0]]), float(trajectory.t[plan.frames[-1]])))
        camera_s.append((float(s_cam.min()), float(s_cam.max())))
        log(f"submap {sid + 1}/{len(plans)}")
    owner = np.array([sid for sid, plan in enumerate(plans) for _ in plan.frames])
    places = derive_places(cells, owner, spans, camera_s, gt)
    try:
        write_places(root / GROUND_TRUTH_DIR, places, gt)
        record_path = root / GROUND_TRUTH_DIR / "simulation.json"
        record = read_json(record_path, SequenceError, what="simulation record")
        record["config"]["ground_truth"] = to_dict(gt)
        atomic_write_text(record_path, json.dumps(record, separators=(",", ":")) + "\n")
        write_sequence_labels(root, places.labels)
    except OSError as exc:
        raise ColonSLAMError(root, f"cannot write the new ground truth ({exc.strerror or exc})") from None
    return places.statistics
