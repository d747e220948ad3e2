"""A CVC-ClinicDB-style clip made from the real endoscopy clip in ../shared (never shipped: its licence
allows development use only, so the frames are built where a test runs).

What a clinical capture card records: 384x288 frames, the endoscope's octagonal view scaled into the
middle, a black (noisy, never exactly 0) border, burnt-in white text in the border (hospital, patient,
date) and a clock in a box that ticks once per second, and lossy compression around it all.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT = 384, 288
VIEW = 276  # side of the endoscope's view in the frame
VIEW_X, VIEW_Y = 96, 6  # top-left corner of the view
SOURCE_VIEW = (0, 0, 192, 192)  # the camera half of the side-by-side clip


def source_frames(video: Path, first: int, count: int) -> list[np.ndarray]:
    """``count`` consecutive RGB frames of the clip's camera half, from frame ``first``."""
    capture = cv2.VideoCapture(str(video))
    frames: list[np.ndarray] = []
    try:
        position = 0
        while len(frames) < count:
            ok, bgr = capture.read()
            if not ok:
                break
            if position >= first:
                x, y, w, h = SOURCE_VIEW
                frames.append(cv2.cvtColor(bgr[y:y + h, x:x + w], cv2.COLOR_BGR2RGB))
            position += 1
    finally:
        capture.release()
    return frames


def _text(image: np.ndarray, text: str, x: int, y: int, scale: float = 0.38) -> None:
    cv2.putText(image, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (235, 235, 235), 1, cv2.LINE_AA)


def capture_card(view: np.ndarray, frame: int, fps: float, rng: np.random.Generator) -> np.ndarray:
    """One endoscope view as a capture card records it (see the module's docstring)."""
    out = rng.integers(0, 9, size=(HEIGHT, WIDTH, 3)).astype(np.uint8)  # a noisy black, not 0
    scaled = cv2.resize(view, (VIEW, VIEW), interpolation=cv2.INTER_CUBIC)
    inside = cv2.resize((view.max(axis=2) > 12).astype(np.uint8), (VIEW, VIEW),
                        interpolation=cv2.INTER_NEAREST).astype(bool)
    region = out[VIEW_Y:VIEW_Y + VIEW, VIEW_X:VIEW_X + VIEW]
    region[inside] = scaled[inside]
    for row, line in enumerate(("HOSPITAL CLINIC", "ENDOSCOPY 2", "ID 0047-113", "M 63Y", "12/03/2007")):
        _text(out, line, 4, 20 + 18 * row)
    seconds = 14 * 3600 + 23 * 60 + 5 + int(frame / fps)
    clock = f"{seconds // 3600:02d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"
    cv2.rectangle(out, (3, 238), (86, 262), (235, 235, 235), 1)
    _text(out, clock, 9, 255)
    _text(out, "CVC", VIEW_X + VIEW - 30, 14)  # over the view's black corner
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def write_polyp_clip(video: Path, out: Path, first: int = 200, count: int = 20, fps: float = 25.0) -> Path:
    """A frame folder ``out/frame_NNN.png`` of ``count`` consecutive capture-card frames."""
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(first)
    for number, view in enumerate(source_frames(video, first, count), start=1):
        image = capture_card(view, number - 1, fps, rng)
        cv2.imwrite(str(out / f"frame_{number:03d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return out
