"""Every member pair of a map's multi-submap nodes fitted without acceptance bounds, against the ground truth.

    .venv/bin/python bench/registration_pairs.py MAP [MAP ...] [--set cache_dir=runs/cache] [--targets 4]

What registration's acceptance bounds are read off (docs/registration.md): for each member of a
node, its fit to up to ``--targets`` other members with upright images, plus its most promising
quarter turn, each with its inliers, the share of correspondences agreeing, the free-space figure
(the share of checked moved points in front of the other's wall) and the true rotation and
translation error. A fit is *right* within 5 degrees and 10 % of the submap's extent, *wrong*
beyond 10 degrees or 20 %. Run it on validation maps only: bounds read off held-out colons would
no longer be tested by them.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.errors import ColonSLAMError, one_line  # noqa: E402
from colonslam.io.sequence import read_sequence  # noqa: E402
from colonslam.register.geometry import extent, rotation_angle_deg  # noqa: E402
from colonslam.register.groundtruth import read_submap_frames, true_sim3  # noqa: E402
from colonslam.register.pair import RegisterConfig, Screens, best_turn, fit_pair  # noqa: E402
from colonslam.register.visibility import visibility  # noqa: E402
from colonslam.topo.config import config_for_reuse, slam_config  # noqa: E402
from colonslam.topo.map import load_map  # noqa: E402
from colonslam.topo.models import Models  # noqa: E402


def verdict(rotation: float, translation: float) -> str:
    if rotation < 5 and translation < 0.1:
        return "right"
    if rotation > 10 or translation > 0.2:
        return "wrong"
    return "near"


def fits(folder: str, sets: list[str], targets: int, config: RegisterConfig) -> list[dict]:
    tmap = load_map(folder)
    sequence = read_sequence(tmap.sequence_root)
    frames = read_submap_frames(sequence.root)
    matcher = Models(slam_config(None, sets, base=config_for_reuse(tmap.config))).matcher()
    unbounded = replace(config, min_inliers=20, min_inlier_ratio=0.0, visibility=False)
    rows = []
    for node, members in enumerate(tmap.nodes):
        if len(members) < 2:
            continue
        screens = Screens(matcher, unbounded)
        for s in members[1:]:
            others = [t for t in members if t != s][:targets]
            jobs = [(t, 0) for t in others]
            turn = best_turn(sequence[s], [sequence[t] for t in others], screens, unbounded) \
                if screens.can_turn() else None
            if turn is not None:
                jobs.append((turn[0].id, turn[1]))
            for t, k in jobs:
                e = fit_pair(sequence[s], sequence[t], sequence.camera, matcher, unbounded, screens, k)
                if e.rotation is None or e.inliers < 3:
                    continue
                scale, rotation, translation = true_sim3(frames, s, t)
                points = np.asarray(sequence[s].points, np.float64)
                centre = np.median(points, axis=0)
                shift = np.linalg.norm(e.scale * e.rotation @ centre + e.translation
                                       - (scale * rotation @ centre + translation)) / (scale * extent(points))
                seen = visibility(sequence[s], sequence[t], sequence.camera, e.scale, e.rotation, e.translation,
                                  config.visibility_tolerance, config.visibility_points, config.visibility_keyframes,
                                  config.radius)
                angle = rotation_angle_deg(e.rotation, rotation)
                rows.append({"colon": sequence.name, "node": node, "source": s, "target": t, "turns": k,
                             "inliers": e.inliers, "share": e.inliers / max(e.correspondences, 1),
                             "free": seen.free_share, "checked": seen.checked, "rotation": angle,
                             "translation": float(shift), "verdict": verdict(angle, float(shift))})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("maps", nargs="+", help="map folders of simulated (validation) sequences")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a matcher option over the map's, e.g. cache_dir=runs/cache")
    parser.add_argument("--targets", type=int, default=4, help="other members each member is fitted to")
    args = parser.parse_args(argv)
    config = RegisterConfig()
    try:
        rows = [row for folder in args.maps for row in fits(folder, args.set, args.targets, config)]
    except ColonSLAMError as error:
        print(f"error: {one_line(str(error))}", file=sys.stderr)
        return 2
    print("| colon | node | pair | turn | inliers | agreeing | in front of the wall | checked | rotation ° "
          "| translation | verdict |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in sorted(rows, key=lambda r: (r["verdict"], r["share"])):
        print(f"| {r['colon']} | {r['node']} | {r['source']} → {r['target']} | {90 * r['turns']}° | {r['inliers']} "
              f"| {100 * r['share']:.0f} % | {100 * r['free']:.1f} % | {r['checked']} | {r['rotation']:.1f} "
              f"| {100 * r['translation']:.1f} % | {r['verdict']} |")
    for name in ("right", "wrong"):
        group = [r for r in rows if r["verdict"] == name and r["inliers"] >= config.min_inliers]
        if group:
            free = [r["free"] for r in group]
            print(f"{name} with >= {config.min_inliers} inliers: {len(group)}, in front of the wall "
                  f"{100 * min(free):.1f}-{100 * max(free):.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
