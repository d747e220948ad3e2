"""Draw a simulated sequence: the colon's centreline, the camera path coloured by submap, a frame strip.

    colonslam simulate --profile demo --seed 7 --out demo_data/sequence
    python examples/plot_simulation.py demo_data/sequence --out simulation.png --strip frames.png
    python examples/plot_simulation.py demo_data/sequence --out docs/images/sim_overview.png \
        --readme-strip docs/images/sim_strip.png --real path/to/endomapper_keyframes \
        --pick "landmark: polyp=6:15"

``--readme-strip`` draws the README's strip: six simulated keyframes chosen from the ground truth
(an insertion frame, a fold-lined transverse colon, a flexure, a landmark in view, a long-term
revisit pair: the same wall minutes apart) beside two real Endomapper keyframes, if ``--real``
points at them. ``--pick ROLE=SUBMAP:INDEX`` overrides a choice.

Reads what `colonslam simulate` wrote (ground_truth/ for the world geometry, the keyframes for
the images), so it works on any simulated sequence, procedural or CT-derived; to find where a
landmark sits on the wall it rebuilds the procedural colon from the recorded seed and settings.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from colonslam.io import read_sequence  # noqa: E402
from colonslam.sim.config import GroundTruthConfig  # noqa: E402
from colonslam.sim.groundtruth import GroundTruth, read_ground_truth, revisit_kinds  # noqa: E402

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


def _keyframe_index(sequence, kf: dict) -> tuple[int, int]:
    names = [k.name for k in sequence[kf["submap"]].keyframes]
    return kf["submap"], names.index(kf["image"])


def _in_view(kf: dict, point: np.ndarray) -> tuple[float, float]:
    """(distance mm, angle from the optical axis in degrees) of a world point for a keyframe."""
    pose = np.asarray(kf["T_world_cam"])
    local = pose[:3, :3].T @ (point - pose[:3, 3])
    dist = float(np.linalg.norm(local))
    return dist, float(np.degrees(np.arccos(np.clip(local[2] / max(dist, 1e-9), -1, 1))))


def landmark_points(gt: GroundTruth) -> list[tuple[str, np.ndarray]]:
    """Each landmark's position on the wall (world mm).

    The procedural colon is rebuilt from the recorded seed and anatomy settings to find the wall
    radius at the landmark; for other worlds the centreline point stands in.
    """
    line = gt.centerline
    s_line, points = np.asarray(line["s"]), np.asarray(line["points"])
    sim = json.loads((Path(gt.root) / "simulation.json").read_text())
    colon = None
    if sim.get("world") == "procedural colon":
        from colonslam.sim.anatomy import build_procedural_colon
        from colonslam.sim.config import AnatomyConfig
        from colonslam.sim.simulate import stream

        colon = build_procedural_colon(AnatomyConfig(**sim["config"]["anatomy"]), stream(sim["seed"], "anatomy"))
    out = []
    for lm in line.get("landmarks", []):
        if colon is None:
            out.append((lm["kind"], points[int(np.argmin(np.abs(s_line - lm["s"])))]))
            continue
        c = colon.centreline
        i = int(c.index(lm["s"]))
        j = int(np.argmin(np.abs(np.angle(np.exp(1j * (colon.angles - lm["theta"]))))))
        r = colon.radius[int(np.argmin(np.abs(colon.ring_s - lm["s"]))), j]
        out.append((lm["kind"], c.points[i] + r * (np.cos(lm["theta"]) * c.n1[i] + np.sin(lm["theta"]) * c.n2[i])))
    return out


def readme_picks(sequence, gt: GroundTruth) -> dict[str, tuple[int, int]]:
    """Role -> (submap, keyframe index): keyframes that show what the simulator models.

    Chosen from ground truth only (segment, phase, pose, centreline, labels), so any seed works;
    the landmark is the one whose centreline point is closest ahead of a keyframe's optical axis.
    """
    kfs = gt.keyframes
    picks: dict[str, tuple[int, int]] = {}

    def middle(candidates: list[dict]) -> dict | None:
        return candidates[len(candidates) // 2] if candidates else None

    first = middle([k for k in kfs if k["phase"] == "insertion" and k["segment"] in ("rectum", "sigmoid")])
    if first:
        picks["insertion"] = _keyframe_index(sequence, first)
    folds = middle([k for k in kfs if k["phase"] != "insertion" and k["segment"] == "transverse"])
    if folds:
        picks["transverse folds"] = _keyframe_index(sequence, folds)
    flexure = middle([k for k in kfs if "flexure" in k["segment"]])
    if flexure:
        picks["flexure"] = _keyframe_index(sequence, flexure)
    revisit = _long_term_pair(sequence, gt)
    used = {sid for sid, _ in revisit} if revisit else set()
    best = None
    for kind, point in landmark_points(gt):
        visible = 0 if kind in ("polyp", "ileocecal_valve") else 100  # raised ones show best
        for k in (k for k in kfs if k["submap"] not in used):
            dist, angle = _in_view(k, point)
            score = visible + angle + dist  # near and central
            if 8 < dist < 40 and angle < 45 and (best is None or score < best[0]):
                best = (score, k, kind)
    if best:
        picks[f"landmark: {best[2].replace('_', ' ')}"] = _keyframe_index(sequence, best[1])
    if revisit:
        picks["revisit: first visit"], picks["revisit: minutes later"] = revisit
    return picks


def _long_term_pair(sequence, gt: GroundTruth) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """The closest-posed keyframes of the long-term revisit with the largest wall overlap."""
    places = [list(p) for p in sequence.labels.places] if sequence.labels else []
    spans = [(s["t_start"], s["t_end"]) for s in sorted(gt.submaps, key=lambda s: s["id"])]
    best = None
    for b, a, kind in revisit_kinds(places, spans, GroundTruthConfig()):
        if kind == "long_term" and (best is None or gt.covisibility[a, b] > best[0]):
            best = (gt.covisibility[a, b], a, b)
    if best is None:
        return None
    _, a, b = best
    ka = [k for k in gt.keyframes if k["submap"] == a]
    kb = [k for k in gt.keyframes if k["submap"] == b]

    def distance(x: dict, y: dict) -> float:
        px, py = np.asarray(x["T_world_cam"]), np.asarray(y["T_world_cam"])
        return float(np.linalg.norm(px[:3, 3] - py[:3, 3]) + 20 * (1 - px[:3, 2] @ py[:3, 2]))

    x, y = min(((x, y) for x in ka for y in kb), key=lambda p: distance(*p))
    return _keyframe_index(sequence, x), _keyframe_index(sequence, y)


def real_keyframes(root: Path, count: int = 2) -> list[tuple[str, np.ndarray]]:
    """A few real Endomapper keyframes (one per exploration) for comparison."""
    from colonslam.io.images import read_image

    out = []
    for seq_dir in sorted(p for p in root.iterdir() if p.is_dir())[:count]:
        images = sorted(seq_dir.glob("*/KeyFrames/*.png"))
        if images:
            pick = images[len(images) // 3]
            out.append((f"real Endomapper\n{seq_dir.name} · {pick.parent.parent.name}/{pick.stem}", read_image(pick)))
    return out


def draw_readme_strip(path: Path, sequence, gt: GroundTruth, picks: dict[str, tuple[int, int]],
                      real: list[tuple[str, np.ndarray]]) -> None:
    by_image = {(k["submap"], k["image"]): k for k in gt.keyframes}
    panels = []
    for role, (sid, k) in picks.items():
        kf = sequence[sid].keyframes[k]
        meta = by_image[(sid, kf.name)]
        panels.append((f"{role}\nsubmap {sid} · {meta['segment'].replace('_', ' ')} · t={meta['t']:.0f} s",
                       kf.load_image()))
    panels += real
    fig = plt.figure(figsize=(1.6 * len(panels), 1.75), dpi=160)
    for i, (title, image) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1)
        ax.imshow(image)
        ax.set_title(title, fontsize=5.2, color="#8b0000" if title.startswith("real") else "black")
        ax.axis("off")
    fig.tight_layout(pad=0.2, w_pad=0.25)
    save_small(fig, path)


def save_small(fig, path: Path) -> None:
    """PNG with a 256-colour palette: README images stay small (< 300 kB) at full frame resolution."""
    from PIL import Image

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    plt.close(fig)
    Image.open(buffer).convert("RGB").quantize(256, dither=Image.Dither.FLOYDSTEINBERG).save(path, optimize=True)
    print(f"wrote {path}")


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
    parser.add_argument("--readme-strip", type=Path, help="write the README strip (simulated roles + real frames)")
    parser.add_argument("--real", type=Path, help="folder of real Endomapper keyframes (seq_*/NNN/KeyFrames)")
    parser.add_argument("--pick", action="append", default=[], metavar="ROLE=SUBMAP:INDEX",
                        help="override one strip choice")
    args = parser.parse_args()
    if args.real and not args.real.is_dir():
        print(f"error: {args.real}: no such folder of real keyframes", file=sys.stderr)
        sys.exit(2)
    sequence = read_sequence(args.sequence)
    gt = read_ground_truth(args.sequence)
    picks = pick_frames(sequence, gt, args.frames)

    fig = plt.figure(figsize=(12, 8.2), dpi=120)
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
    save_small(fig, args.out)
    if args.strip:
        strip = plt.figure(figsize=(2 * args.frames, 2.1), dpi=120)
        draw_strip([strip.add_subplot(1, args.frames, i + 1) for i in range(args.frames)], sequence, gt, picks)
        strip.tight_layout()
        save_small(strip, args.strip)
    if args.readme_strip:
        chosen = readme_picks(sequence, gt)
        for item in args.pick:
            role, _, where = item.partition("=")
            sid, _, k = where.partition(":")
            chosen[role] = (int(sid), int(k))
        for role, (sid, k) in chosen.items():
            print(f"  {role}: submap {sid}, keyframe {k} ({sequence[sid].keyframes[k].name})")
        draw_readme_strip(args.readme_strip, sequence, gt, chosen, real_keyframes(args.real) if args.real else [])


if __name__ == "__main__":
    main()
