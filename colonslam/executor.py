"""One way to run independent pieces of work: on Ray when it is installed, else one after another.

Every heavy loop of the project (sequences of a batch, simulator seeds, training sequences whose
trunk activations are cached, ablation sequences) hands a picklable function and its items to an
``Executor`` and gets results back as they finish. The sequential executor runs them in this
process, in order, so it is also the reference the Ray path must reproduce. This module knows no
stage and no command line: a command turns its flags into ``ExecutorSettings``.

Ray starts embedded on this machine unless an address is given. Embedded, it binds to the
loopback interface only and never reports usage statistics: colonoscopy data stays on the
machine. A task whose worker process dies (killed, out of memory, a crashed node) is retried a
bounded number of times; an exception raised by the function itself is not retried, since bad
input fails the same way every time.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from colonslam.errors import ConfigError
from colonslam.threads import configure_threads, usable_cores

INSTALL_HINT = "pip install 'colonslam[distributed]'"
DEFAULT_RETRIES = 2
# Results here are small (summaries, file names): Ray's default object store (30% of RAM) would take
# shared memory a laptop needs for torch.
EMBEDDED_OBJECT_STORE_BYTES = 256 * 1024 * 1024


@dataclass(frozen=True)
class Resources:
    """What one task asks of the scheduler; ``gpus`` may be a fraction so that tasks share a GPU."""

    cpus: float = 1.0
    gpus: float = 0.0


@dataclass
class TaskError:
    """A task that did not return: the function raised, or its worker died more often than allowed."""

    message: str  # one line
    exception: BaseException | None = None  # the function's own exception, when it raised one

    def reraise(self) -> None:
        if self.exception is not None:
            raise self.exception
        raise RuntimeError(self.message)


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


class SequentialExecutor:
    """The tasks in this process, in order: no Ray, nothing to set up, the reference results."""

    name = "sequential"

    def __init__(self, reason: str = ""):
        self.reason = reason

    def describe(self) -> str:
        return f"sequential on this machine{f' ({self.reason})' if self.reason else ''}"

    def slots(self, resources: Resources) -> int:
        return 1

    def run(self, fn: Callable[[Any], Any], items: Sequence[Any], resources: Resources = Resources(),
            on_start: Callable[[int], None] | None = None) -> Iterator[tuple[int, Any]]:
        for i, item in enumerate(items):
            if on_start is not None:
                on_start(i)
            try:
                value = fn(item)
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as exc:  # handed to the caller, which decides
                value = TaskError(one_line(exc), exc)
            yield i, value

    def close(self) -> None:
        pass

    def __enter__(self) -> SequentialExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RayExecutor:
    """Tasks on Ray: embedded on this machine (``address=None``) or on an existing cluster."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None, retries: int = DEFAULT_RETRIES,
                 num_cpus: int | None = None, num_gpus: int | None = None):
        if workers is not None and workers < 1:
            raise ConfigError("--workers", f"must be >= 1, got {workers}")
        self.address = address
        self.workers = workers
        self.retries = retries
        self.ray = start_ray(address, num_cpus=num_cpus, num_gpus=num_gpus)
        self._remote: dict[Resources, Any] = {}

    def resources(self) -> dict[str, float]:
        return self.ray.cluster_resources()

    def describe(self) -> str:
        total = self.resources()
        gpus = total.get("GPU", 0)
        where = f"cluster at {self.address}" if self.address else "embedded on this machine"
        return (f"Ray {self.ray.__version__}, {where}: {total.get('CPU', 0):g} CPUs"
                f"{f', {gpus:g} GPUs' if gpus else ', no GPU'}")

    def slots(self, resources: Resources) -> int:
        """Tasks that can run at once: the cluster's CPUs (and GPUs) over one task's request."""
        total = self.resources()
        limits = [math.floor(total.get("CPU", 0) / resources.cpus) if resources.cpus > 0 else math.inf]
        if resources.gpus > 0:
            limits.append(math.floor(total.get("GPU", 0) / resources.gpus + 1e-9))
        if self.workers is not None:
            limits.append(self.workers)
        slots = min(limits)
        if slots < 1:
            raise ConfigError("--cpus-per-task" if resources.gpus <= 0 else "--gpus-per-task",
                              f"one task asks for {resources.cpus:g} CPUs and {resources.gpus:g} GPUs; "
                              f"the cluster has {total.get('CPU', 0):g} CPUs and {total.get('GPU', 0):g} GPUs")
        return int(min(slots, 1_000_000))

    def _remote_fn(self, resources: Resources):
        if resources not in self._remote:
            self._remote[resources] = self.ray.remote(_apply).options(
                num_cpus=resources.cpus, num_gpus=resources.gpus, max_retries=self.retries, retry_exceptions=False)
        return self._remote[resources]

    def run(self, fn: Callable[[Any], Any], items: Sequence[Any], resources: Resources = Resources(),
            on_start: Callable[[int], None] | None = None) -> Iterator[tuple[int, Any]]:
        """Results as tasks finish. Only as many tasks as can run are submitted, so the ones in
        flight are the ones running, and an interrupt leaves nothing queued on a cluster."""
        ray = self.ray
        remote = self._remote_fn(resources)
        queue = deque(enumerate(items))
        pending: dict[Any, int] = {}
        try:
            while queue or pending:
                capacity = self.slots(resources)
                while queue and len(pending) < capacity:
                    i, item = queue.popleft()
                    pending[remote.remote(fn, item, resources.cpus)] = i
                    if on_start is not None:
                        on_start(i)
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    i = pending.pop(ref)
                    yield i, self._get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def _get(self, ref) -> Any:
        exceptions = self.ray.exceptions
        try:
            return self.ray.get(ref)
        except exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, BaseException):
                return TaskError(one_line(cause), cause)
            return TaskError(one_line(exc))
        except exceptions.WorkerCrashedError:
            return TaskError(f"its worker process died {self.retries + 1} times (killed, out of memory or a "
                             f"crashed node); see the Ray logs")
        except exceptions.RayError as exc:
            return TaskError(f"{type(exc).__name__}: {one_line(exc).splitlines()[0][:300]}")

    def close(self) -> None:
        pass  # Ray stays up for the process (tests share one instance); it stops when the process exits

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _apply(fn: Callable[[Any], Any], item: Any, cpus: float = 1.0) -> Any:
    """The one remote function: ``fn`` travels with each task, so any picklable callable runs.

    The task uses its CPUs as ``colonslam --threads N`` would (N workers, torch at one thread per
    call), so its decisions are those of ``colonslam run`` on any number of CPUs.
    """
    configure_threads(max(1, int(cpus)))
    return fn(item)


def start_ray(address: str | None, num_cpus: int | None = None, num_gpus: int | None = None):
    """Import Ray and connect it: embedded on 127.0.0.1, or to the cluster at ``address``."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address is None:
        # Ray then uses the loopback address for the node, so every server binds to 127.0.0.1.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    import logging

    import ray

    if ray.is_initialized():
        return ray
    if address is None:
        # The variable is read when Ray is first imported; an earlier import (a notebook, a test
        # session) needs the same switch on the module it already read it into.
        from ray._private import ray_constants

        ray_constants.ENABLE_RAY_CLUSTER = False
    options: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                                   configure_logging=True)
    if address is None:
        # "local": always a new instance, never a cluster that RAY_ADDRESS or an earlier `ray start` names.
        options.update(address="local", num_cpus=num_cpus or usable_cores(),
                       object_store_memory=EMBEDDED_OBJECT_STORE_BYTES)
        if num_gpus is not None:
            options["num_gpus"] = num_gpus
    else:
        options["address"] = address
    try:
        ray.init(**options)
    except ConnectionError as exc:
        raise ConfigError("--address", f"cannot join the Ray cluster ({one_line(exc)})") from None
    if address is None and not _loopback(ray.util.get_node_ip_address()):
        node = ray.util.get_node_ip_address()
        ray.shutdown()
        raise ConfigError("ray", f"embedded Ray would listen on {node}, not only on this machine; start a "
                                 f"cluster yourself and pass --address to share it on the network")
    return ray


def _loopback(address: str) -> bool:
    import ipaddress

    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return address == "localhost"


def make_executor(address: str | None = None, workers: int | None = None, sequential: bool = False,
                  retries: int = DEFAULT_RETRIES, log: Callable[[str], None] | None = None):
    """Ray when it is installed (and not turned off), else the sequential executor, saying so."""
    if sequential:
        if address is not None:
            raise ConfigError("--address", "--address needs Ray; it cannot be combined with --sequential")
        return SequentialExecutor("--sequential")
    try:
        import ray  # noqa: F401
    except ImportError:
        if address is not None:
            raise ConfigError("--address", f"joining a Ray cluster needs Ray: {INSTALL_HINT}") from None
        if log is not None:
            log(f"Ray is not installed ({INSTALL_HINT}): running the tasks one after another on this machine")
        return SequentialExecutor("Ray not installed")
    return RayExecutor(address, workers, retries)


@dataclass(frozen=True)
class ExecutorSettings:
    """Where a loop's pieces run, as plain values (a command fills them from its flags).

    ``ray_by_default=False`` is for loops whose pieces are few and each needs all of a laptop's
    memory (training, the ablation): they stay sequential unless an address or a worker count asks
    for Ray."""

    address: str | None = None
    workers: int | None = None
    sequential: bool = False
    retries: int = DEFAULT_RETRIES
    ray_by_default: bool = True


def executor_for(settings: ExecutorSettings, log: Callable[[str], None] | None = None):
    """The executor the settings ask for (see ``make_executor``)."""
    if not settings.ray_by_default and settings.address is None and settings.workers is None:
        return SequentialExecutor()
    return make_executor(settings.address, settings.workers, settings.sequential, settings.retries, log=log)


def map_ordered(executor, fn: Callable[[Any], Any], items: Sequence[Any], resources: Resources = Resources(),
                on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
    """Every item's result in the items' order; the first failure (in item order) is raised."""
    results: list[Any] = [None] * len(items)
    for i, value in executor.run(fn, items, resources):
        results[i] = value
        if on_done is not None and not isinstance(value, TaskError):
            on_done(i, value)
    for value in results:
        if isinstance(value, TaskError):
            value.reraise()
    return results
