"""The localization network's checkpoint, and the ready PlaceScorer loaded from one.

A checkpoint holds only what training changed, plus how to rebuild the rest.

A checkpoint names its backbone and base weights (ImageNet from the wheel, or an Endo-FM file by
digest), and stores the fine-tuned tail and the MLP (float16 by default: the shipped file stays a
few MB), the calibrated thresholds of each scoring mode, the training configuration and its log.
It is a plain ``torch.save`` dict of tensors, numbers and strings, read with ``weights_only=True``.
"""

from __future__ import annotations

import datetime
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from colonslam import __version__
from colonslam.errors import ConfigError, WeightsError
from colonslam.features.backbones import Backbone, BackboneConfig, build_backbone
from colonslam.features.descriptors import DescriptorExtractor
from colonslam.features.network import CosineScorer, NetworkScorer, PlaceMLP, head_dims, update_digest
from colonslam.io.atomic import atomic_path
from colonslam.io.paths import check_regular_file

ASSETS = Path(__file__).resolve().parents[2] / "assets"
DEFAULT_CHECKPOINT = ASSETS / "colonslam-L-efficientnet-lite0.pt"

CHECKPOINT_FORMAT = "colonslam-place-network"
CHECKPOINT_VERSION = 1


@dataclass
class PlaceNetwork:
    """A backbone with its fine-tuned tail, the MLP head and the calibrated thresholds."""

    backbone: Backbone
    head: torch.nn.Module
    thresholds: dict[str, float] = field(default_factory=dict)
    info: dict = field(default_factory=dict)  # training config, log, calibration details, metrics
    model_id: str = "untrained"


def _pack(state: dict[str, torch.Tensor], half: bool) -> dict[str, torch.Tensor]:
    return {k: (v.half() if half and v.is_floating_point() else v).detach().cpu().contiguous()
            for k, v in state.items()}


def save_checkpoint(path: str | Path, network: PlaceNetwork, half: bool = True) -> None:
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "backbone": asdict(network.backbone.config) | {"weights_id": network.backbone.weights_id},
        "head_dims": list(head_dims(network.head)),
        "tail": _pack(network.backbone.tail_state(), half),
        "head": _pack(network.head.state_dict(), half),
        "thresholds": {k: float(v) for k, v in network.thresholds.items()},
        "info": network.info,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "colonslam_version": __version__,
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def read_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    check_regular_file(path, WeightsError, "checkpoint file")
    if not path.is_file():
        raise WeightsError(path, "checkpoint file does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise WeightsError(path, f"not a readable checkpoint ({exc.__class__.__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise WeightsError(path, f"not a ColonSLAM localization-network checkpoint (format must be "
                                 f"{CHECKPOINT_FORMAT!r})")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise WeightsError(path, f"checkpoint version {payload.get('version')!r} is not supported "
                                 f"(this ColonSLAM reads version {CHECKPOINT_VERSION})")
    return payload


def is_checkpoint(path: str | Path) -> bool:
    """True for a file ``read_checkpoint`` accepts: what ``train --out`` may replace without ``--overwrite``."""
    try:
        read_checkpoint(path)
    except WeightsError:
        return False
    return True


def weights_digest(payload: dict) -> str:
    """What a checkpoint's descriptors depend on: base weights, backbone settings and the stored
    tail. Thresholds, logs and the head do not change a descriptor, so a re-calibrated checkpoint
    keeps its descriptor caches."""
    import hashlib
    import json

    h = hashlib.blake2b(digest_size=8)
    h.update(json.dumps(payload["backbone"], sort_keys=True, default=str).encode())
    update_digest(h, payload["tail"])
    return h.hexdigest()


def load_checkpoint(path: str | Path, endofm_weights: str | None = None) -> PlaceNetwork:
    """Rebuild the network: base weights from their source, then the stored tail and head."""
    path = Path(path)
    payload = read_checkpoint(path)
    stored = dict(payload["backbone"])
    weights_id = stored.pop("weights_id", None)
    if endofm_weights is not None:
        stored["endofm_weights"] = endofm_weights
    try:
        config = BackboneConfig(**stored)
    except TypeError as exc:
        raise WeightsError(path, f"unknown backbone settings ({exc})") from None
    backbone = build_backbone(config)
    if weights_id is not None and backbone.weights_id != weights_id:
        raise WeightsError(path, f"trained on base weights {weights_id}, but {backbone.weights_id} is installed")
    head = PlaceMLP(tuple(payload["head_dims"]))
    try:
        backbone.load_tail_state(payload["tail"])
        head.load_state_dict({k: v.float() for k, v in payload["head"].items()})
    except (ValueError, RuntimeError) as exc:
        raise WeightsError(path, f"checkpoint does not fit its own architecture ({str(exc)[:200]})") from None
    model_id = f"weights:{weights_digest(payload)}"
    return PlaceNetwork(backbone, head.eval(), dict(payload.get("thresholds", {})), dict(payload.get("info", {})),
                        model_id)


def checkpoint_file(checkpoint: str | Path | None) -> Path:
    """The checkpoint a run names (None: the shipped one), refused when it is not there."""
    path = Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT
    check_regular_file(path, WeightsError, "checkpoint file")
    if not path.is_file():
        hint = ("the shipped checkpoint is missing from assets/ (reinstall ColonSLAM from its repository, "
                "or train one with `colonslam train`)" if checkpoint is None else "checkpoint file does not exist")
        raise WeightsError(path, hint)
    return path


_THRESHOLDS: dict[tuple, dict[str, float]] = {}


def stored_thresholds(checkpoint: str | Path | None) -> dict[str, float]:
    """The calibrated thresholds a checkpoint holds, read without building its network (a run's
    settings need th_sim before any model loads; the file is read once per process and version)."""
    path = checkpoint_file(checkpoint)
    stat = path.stat()
    key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size)
    if key not in _THRESHOLDS:
        _THRESHOLDS[key] = {k: float(v) for k, v in read_checkpoint(path).get("thresholds", {}).items()}
    return dict(_THRESHOLDS[key])


def calibrated(thresholds: dict[str, float], key: str, acceptance: str | None, path: str | Path) -> float:
    """The threshold calibrated for ``key`` (network, retrieval, full, ...) in a loop with ``acceptance``:
    ``"<key>@<acceptance>"`` when the checkpoint holds one, else the key's own."""
    if key not in thresholds:
        raise WeightsError(path, f"checkpoint holds no calibrated threshold for {key!r}; pass one explicitly")
    return float(thresholds.get(f"{key}@{acceptance}", thresholds[key]))


def loop_th_sim(checkpoint: str | Path | None, loop_mode: str, acceptance: str | None) -> float:
    """th_sim for a loop mode with the checkpoint's scorer: what ``load_scorer`` gives that loop
    (retrieval: the cosine's; full: its own calibration when the checkpoint has one; else the network's)."""
    path = checkpoint_file(checkpoint)
    thresholds = stored_thresholds(path)
    key = "retrieval" if loop_mode == "retrieval" else "network"
    if loop_mode == "full" and "full" in thresholds:
        calibrated(thresholds, key, acceptance, path)  # a checkpoint without the scorer's own is refused as load_scorer does
        key = "full"
    return calibrated(thresholds, key, acceptance, path)


def load_scorer(mode: str = "network", checkpoint: str | Path | None = None, cache_dir: str | Path | None = None,
                threshold: float | None = None, pretrained_backbone: bool = False,
                endofm_weights: str | None = None, batch_size: int = 8, device: torch.device | str | None = "auto",
                acceptance: str | None = None):
    """A ready PlaceScorer. With no ``checkpoint`` the shipped one in assets/ is used.

    ``mode="retrieval"`` scores by cosine with the checkpoint's fine-tuned backbone; with
    ``pretrained_backbone`` the untouched ImageNet (or Endo-FM) backbone is used instead: the
    untrained baseline. Each uses its own threshold calibrated on validation sequences and stored
    in the checkpoint, unless ``threshold`` is given. A threshold depends on the loop it was
    calibrated in: ``acceptance`` (the loop's rule, topo.config) picks ``"<mode>@<acceptance>"``
    when the checkpoint holds one (the paper's rule: ``network@best``), else the mode's own.
    ``device`` runs the backbone and the head (``auto``: CUDA when present).
    """
    if mode not in ("network", "retrieval"):
        raise ConfigError(None, f"unknown scoring mode {mode!r} (use network or retrieval)")
    path = checkpoint_file(checkpoint)
    network = load_checkpoint(path, endofm_weights=endofm_weights)
    if mode == "network" and pretrained_backbone:
        raise ConfigError(None, "pretrained_backbone applies to mode='retrieval' only (the MLP was trained "
                                "with the fine-tuned backbone)")
    key = "retrieval-pretrained" if pretrained_backbone else mode
    if threshold is None:
        threshold = calibrated(network.thresholds, key, acceptance, path)
    backbone, model_id = network.backbone, network.model_id
    if pretrained_backbone:
        backbone, model_id = build_backbone(backbone.config), "pretrained"
    extractor = DescriptorExtractor(backbone, model_id, disk_dir=cache_dir, batch_size=batch_size, device=device)
    if mode == "network":
        scorer = NetworkScorer(extractor, network.head, threshold)
        # the full method (LightGlue first) may have its own th_sim, calibrated in its own loop
        if "full" in network.thresholds:
            scorer.loop_thresholds = {"full": calibrated(network.thresholds, "full", acceptance, path)}
        return scorer
    return CosineScorer(extractor, threshold)
