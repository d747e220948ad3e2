"""Image files in and out, RGB uint8 everywhere inside the engine.

Keyframes are decoded with Pillow from bytes read by Python: it reports a broken file as an
exception instead of printing to the terminal, it reads any path the operating system can name
(OpenCV's ``imread`` crashes on file names that are not valid UTF-8), and it gives the declared
size before decoding, so that a small file declaring an enormous image is refused before it takes
gigabytes of memory. Encoding (our own output) stays with OpenCV.
"""

from __future__ import annotations

import io
import re
import warnings
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

from colonslam.errors import SequenceError
from colonslam.io.paths import check_regular_file

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
# A keyframe larger than this is refused before decoding: 40 megapixels (e.g. 8000x5000) is far
# above any endoscope (1-8 MP) and decodes to 120 MB; a hostile 16000x16000 PNG would take 768 MB.
MAX_IMAGE_PIXELS = 40_000_000
# Smaller keyframes carry no usable place information (and break local-feature extraction).
MIN_IMAGE_SIDE = 16
_FORMATS = ("PNG", "JPEG")
_HEAD = 1 << 16  # the header sits in the first bytes for PNG; JPEG metadata (EXIF, ICC) may push it further
_TAIL = 1 << 12  # where a whole file's end marker must be (room for a little trailing padding)
_PNG_END = b"\0\0\0\0IEND\xaeB`\x82"  # the IEND chunk, CRC included: the last chunk of every PNG
_JPEG_SCAN, _JPEG_END = b"\xff\xda", b"\xff\xd9"  # start of scan, end of image
# Pillow's own, looser limit would print a warning line for images the check below refuses anyway.
warnings.filterwarnings("ignore", category=Image.DecompressionBombWarning)


def _too_large(path: Path, declared: str) -> SequenceError:
    return SequenceError(path, f"image declares {declared}, more than the limit of "
                               f"{MAX_IMAGE_PIXELS // 1_000_000} megapixels per keyframe")


def _open(data: bytes, path: Path) -> Image.Image:
    try:
        image = Image.open(io.BytesIO(data), formats=_FORMATS)
    except Image.DecompressionBombError as exc:  # beyond even Pillow's limit: it states the pixel count
        count = re.search(r"\((\d+) pixels\)", str(exc))
        raise _too_large(path, f"{int(count.group(1)) / 1e6:.0f} megapixels" if count else "hundreds of megapixels") \
            from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        raise SequenceError(path, "image cannot be decoded (corrupt, or not a PNG or JPEG image)") from None
    width, height = image.size
    if width * height > MAX_IMAGE_PIXELS:
        image.close()
        raise _too_large(path, f"{width}x{height} pixels")
    if min(width, height) < MIN_IMAGE_SIDE:
        image.close()
        raise SequenceError(path, f"image is {width}x{height} pixels; keyframes need at least "
                                  f"{MIN_IMAGE_SIDE} pixels on each side")
    return image


def _read_bytes(path: Path, limit: int | None = None, from_end: bool = False) -> bytes:
    """The file, or its first (``from_end``: last) ``limit`` bytes, with one-line errors."""
    check_regular_file(path, SequenceError, "image file")
    try:
        with open(path, "rb") as handle:
            if limit is None:
                return handle.read()
            if from_end:
                handle.seek(max(0, handle.seek(0, io.SEEK_END) - limit))
            return handle.read(limit)
    except FileNotFoundError:
        raise SequenceError(path, "image file does not exist") from None
    except IsADirectoryError:
        raise SequenceError(path, "is a folder, not an image file") from None
    except OSError as exc:
        raise SequenceError(path, f"cannot read image ({exc.strerror or exc})") from None


def _header(path: Path) -> tuple[Image.Image, bytes | None]:
    """The opened (not decoded) image and, when it was read whole, the file's bytes."""
    data = _read_bytes(path, _HEAD)
    try:
        return _open(data, path), data if len(data) < _HEAD else None
    except SequenceError:
        if len(data) < _HEAD:
            raise
        data = _read_bytes(path)  # the JPEG frame header lies beyond the first block
        return _open(data, path), data


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) from the file's header, checked against the size limits, without decoding."""
    image, _ = _header(Path(path))
    with image:
        return image.size


def _ends_whole(tail: bytes, kind: str) -> bool:
    """Whether the last bytes of a file end it as a complete PNG (its IEND chunk) or JPEG (an
    end-of-image marker after the last start of scan; neither marker occurs inside scan data)."""
    if kind == "PNG":
        return _PNG_END in tail
    return tail.rfind(_JPEG_END) > tail.rfind(_JPEG_SCAN)


def check_keyframe(path: str | Path) -> tuple[int, int]:
    """``image_size``, and the file must be whole: what a sequence checks of every keyframe on opening.

    A truncated file has a valid header, so ``image_size`` alone passes it and the run fails at that
    keyframe, hours in. Decoding every image up front would double a run's decoding; instead the
    file's last few kilobytes must hold its end marker. A file that does not end as usual (trailing
    data after the marker, say) is decoded whole, as ``colonslam info`` does, and refused only if
    that fails.
    """
    path = Path(path)
    image, whole = _header(path)
    with image:
        size, kind = image.size, image.format
    tail = whole[-_TAIL:] if whole is not None else _read_bytes(path, _TAIL, from_end=True)
    if not _ends_whole(tail, kind):
        read_image(path)
    return size


def decode_image(data: bytes, path: str | Path = "<bytes>") -> np.ndarray:
    """RGB uint8 (H, W, 3) from PNG or JPEG bytes; 16-bit images keep their 8 most significant bits."""
    path = Path(path)
    with _open(data, path) as image:
        try:
            image.load()
        except (OSError, ValueError, SyntaxError, EOFError):
            raise SequenceError(path, "image cannot be decoded (truncated or corrupt)") from None
        if image.mode.startswith("I"):  # 16-bit grey (Pillow opens it as I;16 or I)
            grey = (np.clip(np.asarray(image, dtype=np.int64), 0, 65535) >> 8).astype(np.uint8)
            return np.repeat(grey[:, :, None], 3, axis=2)
        return np.ascontiguousarray(np.asarray(image.convert("RGB"), dtype=np.uint8))


def read_image(path: str | Path) -> np.ndarray:
    path = Path(path)
    return decode_image(_read_bytes(path), path)


def encode_image(rgb: np.ndarray, suffix: str = ".png", jpeg_quality: int = 90) -> bytes:
    """PNG/JPEG bytes of an RGB image, or of a single-channel one (8- or 16-bit grey, e.g. depth)."""
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if suffix in (".jpg", ".jpeg") else []
    pixels = np.ascontiguousarray(rgb)
    ok, buf = cv2.imencode(suffix, pixels if pixels.ndim == 2 else cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError(f"cannot encode image as {suffix}")
    return buf.tobytes()


def write_image(path: str | Path, rgb: np.ndarray) -> None:
    from colonslam.io.atomic import atomic_write_bytes

    path = Path(path)
    atomic_write_bytes(path, encode_image(rgb, path.suffix.lower()))
