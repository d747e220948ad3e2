"""The frozen trunk's activations of many training sequences, one executor task per sequence.

Activations are computed per sequence in the same batches as the sequential path, so training reads
the same numbers from the disk cache whichever executor filled it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from colonslam.executor import Resources, map_ordered
from colonslam.io.atomic import scratch_folder

_BACKBONES: dict[object, object] = {}  # per process: each worker builds the trunk once


@dataclass(frozen=True)
class TrunkJob:
    sequence: str
    backbone: object  # BackboneConfig
    cache_dir: str
    batch_size: int


def cache_trunk(job: TrunkJob) -> int:
    """Compute (or find) one sequence's trunk activations in the disk cache; returns the keyframes."""
    from colonslam.features.backbones import build_backbone
    from colonslam.features.cache import ArrayCache
    from colonslam.io.sequence import read_sequence
    from colonslam.training.data import trunk_features

    backbone = _BACKBONES.get(job.backbone)
    if backbone is None:
        backbone = _BACKBONES.setdefault(job.backbone, build_backbone(job.backbone))
    sequence = read_sequence(job.sequence)
    keyframes = [kf for s in sequence.submaps for kf in s.keyframes]
    trunk_features(backbone, keyframes, ArrayCache("trunk", max_items=1, disk_dir=job.cache_dir), job.batch_size)
    return len(keyframes)


def cache_trunk_activations(paths: Sequence[str | Path], backbone_config, cache_dir: str | Path, batch_size: int,
                            executor, on_done: Callable[[int, int], None] | None = None) -> int:
    """Fill ``cache_dir`` with every sequence's activations, one task per sequence; training then
    reads them from disk. Returns the number of keyframes."""
    jobs = [TrunkJob(str(p), backbone_config, str(cache_dir), batch_size) for p in paths]
    return sum(map_ordered(executor, cache_trunk, jobs, Resources(cpus=1), on_done=on_done))


@contextlib.contextmanager
def prefilled_trunk_cache(paths: Sequence[str | Path], config, cache_dir: str | Path | None, executor,
                          scratch_parent: str | Path = ".", log: Callable[[str], None] | None = None
                          ) -> Iterator[str | None]:
    """The cache folder training should read, filled by the executor first when it is parallel.

    Sequentially there is nothing to prefill (training computes each activation once anyway).
    In parallel without ``--cache-dir`` the activations go to a scratch folder beside the output,
    removed afterwards; on a cluster, pass a ``--cache-dir`` every node can write."""
    if executor.name == "sequential":
        yield None if cache_dir is None else str(cache_dir)
        return
    with contextlib.ExitStack() as stack:
        if cache_dir is None:  # (a killed run's scratch folder is removed by the next one)
            cache_dir = stack.enter_context(scratch_folder(scratch_parent, "colonslam-trunk"))
        if log is not None:
            log(f"trunk activations of {len(paths)} sequences into {cache_dir}; {executor.describe()}")
        cache_trunk_activations(paths, config.backbone, cache_dir, config.trunk_batch, executor)
        yield str(cache_dir)
