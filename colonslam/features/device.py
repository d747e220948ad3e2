"""Which device the models run on: the GPU when there is one, or what the user asked for.

One resolver for every model of the loop (global descriptors, the MLP head, local features,
LightGlue), so a run is on one device and says which. Asking for CUDA where there is none is a
configuration error, not a silent fall-back to a run 50x slower.
"""

from __future__ import annotations

import torch

from colonslam.errors import ConfigError

DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str | torch.device | None = "auto") -> torch.device:
    """``auto`` (or None): CUDA when available, else the CPU; ``cpu``; ``cuda`` or ``cuda:N``."""
    if isinstance(name, torch.device):
        name = str(name)
    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or (isinstance(name, str) and name.startswith("cuda:") and name[5:].isdigit()):
        if not torch.cuda.is_available():
            raise ConfigError("device", f"{name!r} was asked for but torch sees no CUDA device "
                                        f"(use device=cpu or device=auto)")
        index = int(name[5:]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise ConfigError("device", f"{name!r}: only {torch.cuda.device_count()} CUDA device(s) present")
        return torch.device(name)
    raise ConfigError("device", f"unknown device {name!r} (use auto, cpu, cuda or cuda:N)")


def describe_device(device: torch.device) -> str:
    """A one-line description for logs, map.json and benchmark output."""
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        props = torch.cuda.get_device_properties(index)
        return f"cuda:{index} ({props.name}, {props.total_memory / 2**30:.0f} GiB)"
    from colonslam.threads import workers

    return f"cpu ({workers()} workers, {torch.get_num_threads()} torch threads per call)"


def half_precision_ok(device: torch.device) -> bool:
    """fp16 is used only where it is fast and safe: CUDA (CPUs have no fast fp16 kernels)."""
    return device.type == "cuda"
