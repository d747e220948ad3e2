"""What several commands share: turning their flags into the library's plain settings."""

from __future__ import annotations

from collections.abc import Callable

from colonslam.executor import ExecutorSettings, executor_for
from colonslam.io.paths import check_output_folder
from colonslam.topo.config import SLAMConfig
from colonslam.topo.settings import Settings


def executor_settings(args, ray_by_default: bool) -> ExecutorSettings:
    """``--address`` / ``--workers`` / ``--sequential`` (and ``--retries`` where a command has it)."""
    retries = getattr(args, "retries", None)
    return ExecutorSettings(getattr(args, "address", None), getattr(args, "workers", None),
                            getattr(args, "sequential", False), ray_by_default=ray_by_default,
                            **({} if retries is None else {"retries": retries}))


def executor_from_args(args, ray_by_default: bool, log: Callable[[str], None] | None = None):
    """The executor a command's flags ask for (``colonslam.executor.executor_for``)."""
    return executor_for(executor_settings(args, ray_by_default), log)


def check_cache_dir(config: Settings | SLAMConfig) -> None:
    if config.cache_dir:
        check_output_folder(config.cache_dir)
