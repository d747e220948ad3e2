"""The front end's summary for people: what a run of ``run_frontend`` wrote, skipped and cost.

Shared by ``colonslam video`` and ``colonslam batch`` (which logs it per video).
"""

from __future__ import annotations

from pathlib import Path


def format_report(report: dict, out: Path, resumed: bool = False) -> str:
    f = report["frames"]
    skipped = {k: v for k, v in f["skipped"].items() if v}
    submaps = report["submaps"]
    posed = [s for s in submaps if s["posed"]]
    keyframes = sum(s["keyframes"] for s in submaps)
    duration = report["duration_s"]
    lines = [(f"wrote {out}{' (resumed)' if resumed else ''}: {len(submaps)} submaps, {keyframes} keyframes, "
              f"{len(posed)} with poses and {sum(s['points'] for s in posed)} points"),
             (f"  frames: {f['input']} in the input ({duration:.1f} s), {f['processed']} processed (stride "
              f"{report['stride']}), {f['usable']} usable, {f['tracked']} tracked"),
             "  skipped: " + (", ".join(f"{v} {k.replace('_', ' ')}" for k, v in skipped.items()) or "none"),
             (f"  tracking lost {report['tracking_losses']} times; {len(report['short_runs'])} tracked runs too short "
              f"for a submap")]
    unposed = [s for s in submaps if not s["posed"]]
    if unposed:
        lines.append("  without poses: " + ", ".join(f"{s['name']} ({s['status']})" for s in unposed))
    t = report["timings"]
    lines.append(f"  time: {report['seconds']:.1f} s ({report['seconds'] / max(duration, 1e-9):.2f}x the video's "
                 f"duration): " + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()))
    overlay = report.get("overlay")
    if overlay:
        lines.append(f"  overlay: burnt-in text and boxes masked ({100 * overlay['border']:.1f} % of the frame in the "
                     f"border, {100 * overlay['over_view']:.1f} % over the view)")
    if report.get("camera_guessed"):
        lines.append("  camera: guessed (a fisheye of the default field of view); pass --camera for metric accuracy")
    return "\n".join(lines)
