"""Per-image results computed once: a bounded in-memory LRU, optionally backed by a disk folder.

Keys are the image's content hash plus the extractor's configuration key, so a renamed file hits
and a changed file or setting misses. Both local features and global descriptors use this.
"""

from __future__ import annotations

import functools
import hashlib
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from colonslam.errors import OutputError
from colonslam.io.atomic import atomic_path, remove_stale_temporaries
from colonslam.io.paths import check_regular_file

Arrays = dict[str, np.ndarray]

def image_digest(path: str | Path) -> str:
    """Content hash of an image file (memoised by path, size and mtime: an edited file is hashed again)."""
    path = Path(path)
    stat = path.stat()
    return _file_digest(str(path.resolve()), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=1 << 16)
def _file_digest(path: str, size: int, mtime_ns: int) -> str:
    return hashlib.blake2b(Path(path).read_bytes(), digest_size=16).hexdigest()


def config_key(*parts: object) -> str:
    """A short stable key for an extractor configuration (name, weights, sizes, thresholds)."""
    return hashlib.blake2b(repr(parts).encode(), digest_size=6).hexdigest()


class ArrayCache:
    """Thread-safe LRU of per-image array dicts; ``disk_dir`` makes results survive the process."""

    def __init__(self, namespace: str, max_items: int = 4096, disk_dir: str | Path | None = None):
        self.namespace = namespace
        self.max_items = max_items
        self.disk_dir = Path(disk_dir) / namespace if disk_dir else None
        self._items: OrderedDict[str, Arrays] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0
        self.disk_hits = 0
        self._swept = False  # the disk folder's leftovers of killed writes removed (once: it may hold 100k entries)

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key: str) -> Arrays | None:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                self.hits += 1
                return self._items[key]
        if self.disk_dir is not None:
            path = self.disk_dir / f"{key}.npz"
            if path.exists():
                check_regular_file(path, OutputError, "feature cache entry")  # np.load of a FIFO never returns
                try:
                    with np.load(path) as data:
                        arrays = {k: data[k] for k in data.files}
                except (OSError, ValueError, EOFError):
                    path.unlink(missing_ok=True)  # a damaged cache entry is recomputed, not fatal
                else:
                    with self._lock:
                        self.disk_hits += 1
                    self._remember(key, arrays)
                    return arrays
        with self._lock:
            self.misses += 1
        return None

    def put(self, key: str, arrays: Arrays) -> None:
        self._remember(key, arrays)
        if self.disk_dir is not None:
            self.disk_dir.mkdir(parents=True, exist_ok=True)
            if not self._swept:
                remove_stale_temporaries(self.disk_dir)
                self._swept = True
            with atomic_path(self.disk_dir / f"{key}.npz", clean=False) as tmp:
                np.savez(tmp, **arrays)

    def _remember(self, key: str, arrays: Arrays) -> None:
        with self._lock:
            self._items[key] = arrays
            self._items.move_to_end(key)
            while len(self._items) > self.max_items:
                self._items.popitem(last=False)
