"""Picture of one reconstructed submap: a keyframe, its points projected into it, and the 3D cloud with the cameras.

    python examples/plot_submap.py SEQUENCE --submap 2 --out submap.png

The middle panel projects the submap's points into its middle keyframe with the sequence's camera
(points land on the structures they were triangulated from when poses and camera agree); the right
panel shows the points and the keyframe trajectory from above the first camera.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from colonslam.errors import ColonSLAMError
from colonslam.io import read_sequence


def project(camera, points_cam: np.ndarray) -> np.ndarray:
    """Pixels of camera-frame points (Kannala-Brandt or pinhole without distortion)."""
    x, y, z = points_cam.T
    if camera.model == "kannala_brandt":
        r = np.hypot(x, y)
        theta = np.arctan2(r, z)
        k = (list(camera.k) + [0.0] * 4)[:4]
        d = theta * (1 + k[0] * theta ** 2 + k[1] * theta ** 4 + k[2] * theta ** 6 + k[3] * theta ** 8)
        scale = np.where(r > 1e-12, d / np.maximum(r, 1e-12), 0.0)
        return np.stack([camera.fx * scale * x + camera.cx, camera.fy * scale * y + camera.cy], axis=1)
    return np.stack([camera.fx * x / z + camera.cx, camera.fy * y / z + camera.cy], axis=1)


def plot_submap(sequence_dir: str | Path, submap_id: int, out: str | Path, title: str | None = None,
                dpi: int = 110) -> Path:
    sequence = read_sequence(sequence_dir)
    if not 0 <= submap_id < len(sequence):
        raise ColonSLAMError(sequence_dir, f"no submap {submap_id} (the sequence has {len(sequence)})")
    submap = sequence[submap_id]
    if not submap.has_poses or not submap.has_points:
        raise ColonSLAMError(submap.path, "this submap has no poses or no points to draw")
    middle = submap.keyframes[len(submap.keyframes) // 2]
    image = middle.load_image()
    points = submap.points.astype(np.float64)
    fig = plt.figure(figsize=(15, 5), dpi=dpi)
    ax = fig.add_subplot(1, 3, 1)
    ax.imshow(image)
    ax.set_title(f"keyframe {middle.frame}")
    ax.axis("off")
    ax = fig.add_subplot(1, 3, 2)
    ax.imshow(image)
    cam_from_submap = np.linalg.inv(middle.pose)
    p = points @ cam_from_submap[:3, :3].T + cam_from_submap[:3, 3]
    front = p[:, 2] > 1e-6
    uv = project(sequence.camera, p[front])
    depth = np.linalg.norm(p[front], axis=1)
    ax.scatter(uv[:, 0], uv[:, 1], s=4, c=depth, cmap="turbo")
    ax.set_xlim(0, image.shape[1])
    ax.set_ylim(image.shape[0], 0)
    ax.set_title(f"{len(points)} points projected (colour: distance)")
    ax.axis("off")
    ax = fig.add_subplot(1, 3, 3)
    first = np.linalg.inv(submap.keyframes[0].pose)  # seen from above the first camera: x right, z forward
    q = points @ first[:3, :3].T + first[:3, 3]
    centres = np.array([(first @ kf.pose)[:3, 3] for kf in submap.keyframes])
    lo, hi = np.percentile(q, 3, axis=0), np.percentile(q, 97, axis=0)  # a few far outliers must not shrink the view
    lo, hi = np.minimum(lo, centres.min(axis=0)), np.maximum(hi, centres.max(axis=0))
    span = (hi - lo)[[0, 2]].max() / 2 * 1.1
    mid = (lo + hi) / 2
    shown = ax.scatter(q[:, 0], q[:, 2], s=4, c=-q[:, 1], cmap="viridis", vmin=-hi[1], vmax=-lo[1])
    fig.colorbar(shown, ax=ax, fraction=0.04, label="height above the first camera")
    ax.plot(centres[:, 0], centres[:, 2], "r.-", lw=1.5, ms=5, label="keyframe cameras", zorder=3)
    length = 0.08 * span * 2
    for kf in submap.keyframes[:: max(1, len(submap.keyframes) // 6)]:
        pose = first @ kf.pose
        ax.arrow(pose[0, 3], pose[2, 3], pose[0, 2] * length, pose[2, 2] * length, color="r", width=0,
                 head_width=length * 0.25, zorder=3)
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[2] - span, mid[2] + span)
    ax.set_aspect("equal")
    ax.set_xlabel("x (right)")
    ax.set_ylabel("z (forward)")
    ax.set_title("from above: points and cameras (arrows: viewing direction)")
    ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(title or f"{sequence.name}: submap {submap.name}, {len(submap.keyframes)} keyframes")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sequence")
    parser.add_argument("--submap", type=int, default=0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--title")
    parser.add_argument("--dpi", type=int, default=110)
    args = parser.parse_args(argv)
    try:
        print(plot_submap(args.sequence, args.submap, args.out, args.title, args.dpi))
    except ColonSLAMError as exc:
        print(f"plot_submap: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
