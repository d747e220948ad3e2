"""Frames in: a video file (OpenCV's reader) or a folder of images, cropped, strided, validated.

Everything a user can get wrong is checked before any work starts, and reported as one line
naming the file: a file OpenCV cannot decode, a video with no frames, a folder whose images do
not all have one size, a crop outside the frame, a frame rate that is unknown.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import cv2
import numpy as np

from colonslam.errors import SequenceError
from colonslam.frontend.config import OverlayConfig
from colonslam.frontend.overlay import Overlay, find_overlay
from colonslam.io.images import IMAGE_SUFFIXES, read_image
from colonslam.io.paths import check_regular_file
from colonslam.io.sequence import frame_from_name, natural_key

DEFAULT_FOLDER_FPS = 25.0
Crop = tuple[int, int, int, int]


@dataclass
class Frame:
    index: int  # frame number in the input (position in a video; the number in a file name, else position)
    t: float  # seconds
    rgb: np.ndarray  # (H, W, 3) uint8, cropped
    position: int  # position in the input, counting every frame (strided or not): where a resume starts


def parse_crop(text: str | None) -> Crop | None:
    """``x,y,w,h`` in pixels of the input frame."""
    if text is None:
        return None
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or values[0] < 0 or values[1] < 0 or values[2] <= 0 or values[3] <= 0:
        raise SequenceError("--crop", f"expected x,y,w,h (non-negative integers, w and h > 0), got {text!r}")
    return values  # type: ignore[return-value]


class FrameSource:
    """The input, opened and checked. ``frames(start)`` yields every ``stride``-th frame from ``start``."""

    def __init__(self, path: str | Path, crop: Crop | None = None, fps: float | None = None,
                 stride: int | None = 1, max_frames: int | None = None, process_fps: float | None = None):
        """``stride`` None: the stride whose processed frame rate comes closest to ``process_fps``."""
        self.path = Path(path)
        if stride is not None and stride < 1:
            raise SequenceError("--stride", f"must be at least 1, got {stride}")
        if fps is not None and not fps > 0:
            raise SequenceError("--fps", f"must be positive, got {fps}")
        self.max_frames, self.crop = max_frames, crop
        if not self.path.exists():
            raise SequenceError(self.path, "input does not exist")
        if not os.access(self.path, os.R_OK):
            raise SequenceError(self.path, "cannot be read (permission denied)")
        if self.path.is_dir():
            self.kind = "folder"
            self._files, self._numbers, size = _scan_folder(self.path)
            self.fps = fps or DEFAULT_FOLDER_FPS
            self.num_frames = len(self._files)
        else:
            self.kind = "video"
            check_input_files(self.path)
            self.fps, self.num_frames, size = _probe_video(self.path, fps)
        if max_frames is not None:
            self.num_frames = min(self.num_frames, max_frames)
        self.input_size = size  # (width, height) before cropping
        if crop is not None:
            x, y, w, h = crop
            if x + w > size[0] or y + h > size[1]:
                raise SequenceError(self.path, f"crop {x},{y},{w},{h} does not fit the {size[0]}x{size[1]} frames")
        self.size = (crop[2], crop[3]) if crop else size
        self.overlay: Overlay | None = None  # a capture card's burnt-in text, blanked in every frame
        self.stride = stride or max(1, round(self.image_rate / (process_fps or self.image_rate)))

    @property
    def image_rate(self) -> float:
        """Images per second: the frame rate, or less for a folder of sparse frames (f_0100, f_0108, ...)."""
        if self.kind == "folder" and len(self._numbers) > 1:
            return self.fps / max(float(np.median(np.diff(self._numbers))), 1.0)
        return self.fps

    @property
    def duration(self) -> float:
        """Seconds of video the input covers (a folder of sparse frames: first to last frame number)."""
        if self.kind == "folder":
            numbers = self._numbers[:self.num_frames]
            return (numbers[-1] - numbers[0] + 1) / self.fps
        return self.num_frames / self.fps

    @property
    def num_processed(self) -> int:
        """Frames ``frames()`` yields (for a progress bar; a video's count is the container's estimate)."""
        return (self.num_frames + self.stride - 1) // self.stride

    def fingerprint(self) -> dict:
        """Identifies the input for resuming: a changed file must not resume a run of the old one."""
        stat = self.path.stat()
        info = {"path": str(self.path.resolve()), "kind": self.kind, "crop": self.crop, "fps": self.fps}
        if self.kind == "video":
            info.update(size=stat.st_size, mtime_ns=stat.st_mtime_ns)
        else:
            info.update(files=len(self._files), first=self._files[0].name, last=self._files[-1].name,
                        bytes=sum(f.stat().st_size for f in self._files))
        return info

    def mask_overlay(self, samples: list[np.ndarray], config: OverlayConfig | None = None) -> list[np.ndarray]:
        """Find the burnt-in overlay in frames spread over the input (``sample``); from now on every
        frame comes without it. Returns the samples without it."""
        self.overlay = find_overlay(samples, config)
        return [self.overlay.clean(s) for s in samples] if self.overlay is not None else samples

    def _cropped(self, rgb: np.ndarray) -> np.ndarray:
        if self.crop is not None:
            x, y, w, h = self.crop
            rgb = np.ascontiguousarray(rgb[y:y + h, x:x + w])
        return rgb if self.overlay is None else self.overlay.clean(rgb)

    def frames(self, start: int = 0) -> Iterator[Frame]:
        """Frames at positions ``start``, ``start + stride``, ... (positions count every input frame)."""
        start = start + (-start) % self.stride
        if self.kind == "folder":
            for position in range(start, self.num_frames, self.stride):
                rgb = read_image(self._files[position])
                if (rgb.shape[1], rgb.shape[0]) != self.input_size:
                    raise SequenceError(self._files[position], f"frame is {rgb.shape[1]}x{rgb.shape[0]}, the first "
                                                               f"frame is {self.input_size[0]}x{self.input_size[1]}")
                number = self._numbers[position]
                yield Frame(number, number / self.fps, self._cropped(rgb), position)
            return
        capture = cv2.VideoCapture(str(self.path))
        try:
            position = 0
            while position < start and capture.grab():
                position += 1
            while self.max_frames is None or position < self.max_frames:
                ok, bgr = capture.read()
                if not ok:
                    return
                if position % self.stride == 0:
                    yield Frame(position, position / self.fps, self._cropped(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)), position)
                position += 1
        finally:
            capture.release()

    def sample(self, count: int) -> list[np.ndarray]:
        """Up to ``count`` frames spread over the input (to find the field of view)."""
        if self.kind == "folder":
            picks = np.unique(np.linspace(0, self.num_frames - 1, count).astype(int))
            return [self._cropped(read_image(self._files[i])) for i in picks]
        out = []
        capture = cv2.VideoCapture(str(self.path))
        try:
            step = max(1, self.num_frames // max(count, 1))
            for position in range(self.num_frames):
                ok = capture.grab()
                if not ok or len(out) >= count:
                    break
                if position % step == 0:
                    ok, bgr = capture.retrieve()
                    if ok:
                        out.append(self._cropped(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
        finally:
            capture.release()
        return out


def _probe_video(path: Path, fps: float | None) -> tuple[float, int, tuple[int, int]]:
    if path.stat().st_size == 0:
        raise SequenceError(path, "file is empty (zero frames)")
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            if _looks_like_a_container(path):
                raise SequenceError(path, "video container holds no frames OpenCV can decode (empty or truncated)")
            raise SequenceError(path, "not a video OpenCV can read (expected mp4, avi, mov, ...)")
        ok, bgr = capture.read()
        if not ok or bgr is None:
            raise SequenceError(path, "video holds no frames that can be decoded")
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        rate = fps or float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
    finally:
        capture.release()
    if not rate > 0 or not np.isfinite(rate):
        raise SequenceError(path, "the video does not state its frame rate; pass --fps")
    return rate, max(count, 1), (bgr.shape[1], bgr.shape[0])


def _looks_like_a_container(path: Path) -> bool:
    """MP4/MOV (an 'ftyp' box), AVI (RIFF) or Matroska/WebM magic bytes."""
    with open(path, "rb") as f:
        head = f.read(12)
    return head[4:8] == b"ftyp" or head[:4] in (b"RIFF", b"\x1a\x45\xdf\xa3")


def check_input_files(path: str | Path) -> list[Path]:
    """Refuse a video file or a frame of a frame folder that is not a regular file (a FIFO would
    block the reader; skipping it would drop a frame without a word); the folder's image entries.
    Only file types are looked at, so a command can call it before it prints anything."""
    path = Path(path)
    if not path.is_dir():
        check_regular_file(path, SequenceError, "video file")  # OpenCV would wait on a FIFO
        return []
    named = [p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
    for frame in named:
        check_regular_file(frame, SequenceError, "frame image")
    return named


def _scan_folder(folder: Path) -> tuple[list[Path], list[int], tuple[int, int]]:
    """Images in natural order, their frame numbers, and the common size (header reads only)."""
    from PIL import Image

    named = check_input_files(folder)
    files = sorted((p for p in named if p.is_file()), key=lambda p: natural_key(p.name))
    if not files:
        raise SequenceError(folder, "folder holds no frames (*.png, *.jpg)")
    numbers = [frame_from_name(p.name) for p in files]
    if any(n is None for n in numbers) or any(b <= a for a, b in pairwise(numbers)):
        numbers = list(range(len(files)))  # names without increasing numbers: frames are consecutive
    size = None
    for path in files:
        try:
            with Image.open(path) as image:
                found = image.size
        except Exception:  # noqa: BLE001 - PIL raises several types for a file that is not an image
            raise SequenceError(path, "image cannot be decoded (corrupt or not an image)") from None
        if size is None:
            size = found
        elif found != size:
            raise SequenceError(path, f"frame is {found[0]}x{found[1]}, the first frame is {size[0]}x{size[1]} "
                                      f"(all frames of a folder must have one size)")
    return files, numbers, size  # type: ignore[return-value]
