"""Picture of one reconstructed submap: a keyframe, its points projected into it, and the 3D cloud with the cameras.

    python examples/plot_submap.py SEQUENCE --submap 2 --out submap.png

The middle panel projects the submap's points into its middle keyframe with the sequence's camera
(points land on the structures they were triangulated from when poses and camera agree); the right
panel shows the coloured points and the keyframe trajectory from beside the first camera.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from colonslam.errors import ColonSLAMError  # noqa: E402
from colonslam.io import read_sequence  # noqa: E402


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


def plot_submap(sequence_dir: str | Path, submap_id: int, out: str | Path, title: str | None = None) -> Path:
    sequence = read_sequence(sequence_dir)
    if not 0 <= submap_id < len(sequence):
        raise ColonSLAMError(sequence_dir, f"no submap {submap_id} (the sequence has {len(sequence)})")
    submap = sequence[submap_id]
    if not submap.has_poses or not submap.has_points:
        raise ColonSLAMError(submap.path, "this submap has no poses or no points to draw")
    middle = submap.keyframes[len(submap.keyframes) // 2]
    image = middle.load_image()
    points, colors = submap.points.astype(np.float64), submap.colors
    fig = plt.figure(figsize=(15, 5), dpi=110)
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
    ax = fig.add_subplot(1, 3, 3, projection="3d")
    first = np.linalg.inv(submap.keyframes[0].pose)  # draw in the first camera's frame: z forward, y down
    q = points @ first[:3, :3].T + first[:3, 3]
    centres = np.array([(first @ kf.pose)[:3, 3] for kf in submap.keyframes])
    lo, hi = np.percentile(q, 5, axis=0), np.percentile(q, 95, axis=0)  # a few far outliers must not shrink the view
    lo, hi = np.minimum(lo, centres.min(axis=0)), np.maximum(hi, centres.max(axis=0))
    span = (hi - lo).max() / 2 * 1.1
    mid = (lo + hi) / 2
    inside = np.all((q >= mid - span) & (q <= mid + span), axis=1)
    shown = (colors[inside] / 255.0) if colors is not None else "grey"
    ax.scatter(q[inside, 0], q[inside, 2], -q[inside, 1], s=4, c=shown, depthshade=False)
    ax.plot(centres[:, 0], centres[:, 2], -centres[:, 1], "k.-", lw=1.5, ms=5, label="keyframe cameras")
    length = 0.15 * float(np.percentile(np.linalg.norm(q, axis=1), 50))
    for kf in submap.keyframes[:: max(1, len(submap.keyframes) // 6)]:
        pose = first @ kf.pose
        tip = pose[:3, 3] + pose[:3, 2] * length
        ax.plot([pose[0, 3], tip[0]], [pose[2, 3], tip[2]], [-pose[1, 3], -tip[1]], "r-", lw=1)
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[2] - span, mid[2] + span)
    ax.set_zlim(-mid[1] - span, -mid[1] + span)
    ax.view_init(elev=18, azim=-62)
    ax.set_xlabel("x")
    ax.set_ylabel("z (forward)")
    ax.set_zlabel("-y (up)")
    ax.set_title("points and cameras (red: viewing direction)")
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
    args = parser.parse_args(argv)
    try:
        print(plot_submap(args.sequence, args.submap, args.out, args.title))
    except ColonSLAMError as exc:
        print(f"plot_submap: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
