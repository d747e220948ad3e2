"""Draw a simulated sequence: the colon's centreline, the camera path coloured by submap, a frame strip.

    colonslam simulate --profile demo --seed 7 --out demo_data/sequence
    python examples/plot_simulation.py demo_data/sequence --out simulation.png --strip frames.png

Reads only what `colonslam simulate` wrote (ground_truth/ for the world geometry, the keyframes
for the images), so it works on any simulated sequence, procedural or CT-derived.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from colonslam.io import read_sequence  # noqa: E402
from colonslam.sim.groundtruth import read_ground_truth  # noqa: E402

SEGMENT_COLOURS = {"rectum": "#8c564b", "sigmoid": "#e377c2", "descending": "#7f7f7f", "splenic_flexure": "#bcbd22",
                   "transverse": "#17becf", "hepatic_flexure": "#1f77b4", "ascending": "#ff7f0e", "cecum": "#2ca02c"}


def pick_frames(sequence, gt, count: int) -> list[tuple[int, int]]:
    """(submap, keyframe index) spread over the sequence, preferring different segments."""
    ids = np.linspace(0, len(sequence) - 1, count).round().astype(int)
    return [(int(i), len(sequence[int(i)].keyframes) // 2) for i in ids]


def draw_strip(ax_row, sequence, gt, picks) -> None:
    by_image = {(k["submap"], k["image"]): k for k in gt.keyframes}
    for ax, (sid, k) in zip(ax_row, picks):
        kf = sequence[sid].keyframes[k]
        ax.imshow(kf.load_image())
        meta = by_image[(sid, kf.name)]
        ax.set_title(f"submap {sid} · {meta['segment'].replace('_', ' ')}\n{meta['phase']}, t={meta['t']:.0f} s",
                     fontsize=7)
        ax.axis("off")


def draw_map(ax, sequence, gt) -> None:
    line = gt.centerline
    points = np.asarray(line["points"])
    s = np.asarray(line["s"])
    for seg in line["segments"]:
        sel = (s >= seg["s_start"]) & (s <= seg["s_end"])
        ax.plot(points[sel, 0], points[sel, 2], color=SEGMENT_COLOURS.get(seg["name"], "k"), lw=7, alpha=0.25,
                solid_capstyle="round", label=seg["name"].replace("_", " "))
    tracking = json.loads((Path(gt.root) / "tracking.json").read_text())
    path = np.asarray(tracking["camera_position"])
    ax.plot(path[:, 0], path[:, 2], color="0.6", lw=0.5, label="camera (lost tracking in between)")
    cmap = plt.get_cmap("turbo")
    for sid in range(len(sequence)):
        poses = gt.world_poses(sid)
        c = cmap(sid / max(len(sequence) - 1, 1))
        ax.plot(poses[:, 0, 3], poses[:, 2, 3], ".-", color=c, ms=2.5, lw=1.2)
        ax.annotate(str(sid), poses[len(poses) // 2, [0, 2], 3], fontsize=5, color=c)
    for lm in line.get("landmarks", []):
        i = int(np.argmin(np.abs(s - lm["s"])))
        ax.plot(points[i, 0], points[i, 2], "k*" if lm["kind"] == "polyp" else "kx", ms=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm, patient's left)")
    ax.set_ylabel("z (mm, cranial)")
    ax.legend(fontsize=6, loc="lower left", ncol=2, frameon=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sequence", type=Path)
    parser.add_argument("--out", type=Path, default=Path("simulation.png"))
    parser.add_argument("--strip", type=Path, help="also write the frame strip alone")
    parser.add_argument("--frames", type=int, default=8)
    args = parser.parse_args()
    sequence = read_sequence(args.sequence)
    gt = read_ground_truth(args.sequence)
    picks = pick_frames(sequence, gt, args.frames)

    fig = plt.figure(figsize=(12, 8.2), dpi=150)
    grid = fig.add_gridspec(3, args.frames, height_ratios=[1, 1, 0.55])
    draw_map(fig.add_subplot(grid[:2, : args.frames // 2]), sequence, gt)
    ax = fig.add_subplot(grid[:2, args.frames // 2:])
    overlap = gt.covisibility
    ax.imshow(overlap, cmap="magma", vmin=0, vmax=1)
    places = sequence.labels.places if sequence.labels else []
    for place in places:
        for a in place:
            for b in place:
                if a < b:
                    ax.plot(b, a, "c+", ms=4)
    stats = gt.statistics
    ax.set_title(f"wall overlap between submaps (+: same place in labels.txt)\n{stats['places']} places revisited: "
                 f"{stats['local_revisits']} local, {stats['long_term_revisits']} long-term revisits", fontsize=8)
    ax.set_xlabel("submap")
    ax.set_ylabel("submap")
    draw_strip([fig.add_subplot(grid[2, i]) for i in range(args.frames)], sequence, gt, picks)
    fig.suptitle(f"{sequence.name}: {len(sequence)} submaps, {sequence.num_keyframes} keyframes", fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out)
    print(f"wrote {args.out}")
    if args.strip:
        strip = plt.figure(figsize=(2 * args.frames, 2.1), dpi=120)
        draw_strip([strip.add_subplot(1, args.frames, i + 1) for i in range(args.frames)], sequence, gt, picks)
        strip.tight_layout()
        strip.savefig(args.strip)
        print(f"wrote {args.strip}")


if __name__ == "__main__":
    main()
