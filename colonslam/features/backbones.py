"""Backbones of L as one interface: a frozen trunk, a trainable tail, a pooled L2-normalised descriptor.

The split lets training run the expensive frozen part once per image and cache its activations
(``trunk``), then fine-tune only the tail (``describe_features``) on CPU. Pooling sees the
field-of-view mask so the scope's black corners do not dilute the descriptor.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from colonslam.errors import ConfigError
from colonslam.features.efficientnet import VARIANTS, load_imagenet
from colonslam.features.weights import weight_path

EFFICIENTNETS = tuple(VARIANTS)
BACKBONES = (*EFFICIENTNETS, "endofm")


@dataclass(frozen=True)
class BackboneConfig:
    name: str = "efficientnet-lite0"
    input_size: int | None = None  # None: the size the weights were trained at (Endo-FM: its checkpoint's)
    pooling: Literal["gem", "avg"] = "gem"  # CNN only; EndoFM's descriptor is its CLS token
    gem_p: float = 3.0
    endofm_weights: str | None = None  # path to the Endo-FM checkpoint (endofm only)


# ImageNet statistics for EfficientNet; Endo-FM was pre-trained with its config's 0.45 / 0.225
IMAGENET_STATISTICS = ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225))
NORMALISATION = {name: IMAGENET_STATISTICS for name in EFFICIENTNETS} | {
    "endofm": ((0.45, 0.45, 0.45), (0.225, 0.225, 0.225)),
}


def masked_pool(features: torch.Tensor, mask: torch.Tensor | None, pooling: str, p: float) -> torch.Tensor:
    """(B, C, h, w) -> (B, C). ``mask`` (B, H, W) in [0, 1] weights each cell by its visible area.

    GeM (generalised mean, Radenovic et al.) with p = 3 leans towards the strongest responses, which
    keeps a distinctive fold or vessel from being averaged away by uniform mucosa.
    """
    b, _, h, w = features.shape
    if mask is None:
        weights = features.new_ones(b, 1, h, w)
    else:
        weights = F.adaptive_avg_pool2d(mask[:, None].to(features.dtype), (h, w))
    weights = weights / weights.sum(dim=(2, 3), keepdim=True).clamp_min(1e-6)
    if pooling == "avg":
        return (features * weights).sum(dim=(2, 3))
    if pooling == "gem":
        return ((features.clamp_min(1e-6) ** p) * weights).sum(dim=(2, 3)).clamp_min(1e-12) ** (1.0 / p)
    raise ConfigError(None, f"unknown pooling {pooling!r} (use gem or avg)")


class Backbone(nn.Module):
    """``trunk`` (frozen, cacheable) -> ``describe_features`` (tail + pooling + L2 normalisation)."""

    def __init__(self, config: BackboneConfig, network: nn.Module, weights_id: str):
        super().__init__()
        if config.input_size is None:
            native = VARIANTS[config.name].resolution if config.name in VARIANTS else network.config.image_size
            config = replace(config, input_size=native)
        self.config = config
        self.network = network
        self.weights_id = weights_id  # identifies the base weights for cache keys and checkpoints
        self.mean, self.std = NORMALISATION[config.name]
        self.is_vit = config.name == "endofm"
        self.dim = network.out_channels

    @property
    def name(self) -> str:
        return self.config.name

    def trunk(self, images: torch.Tensor) -> torch.Tensor:
        return self.network.trunk(images)

    def describe_features(self, features: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        out = self.network.tail(features)
        if not self.is_vit:
            out = masked_pool(out, mask, self.config.pooling, self.config.gem_p)
        return F.normalize(out.float(), dim=-1)

    def forward(self, images: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.describe_features(self.trunk(images), mask)

    # -------------------------------------------------------------------- the fine-tuned part
    def tail_parameters(self) -> list[nn.Parameter]:
        return [p for m in self.network.tail_modules() for p in m.parameters()]

    def tail_state(self) -> dict[str, torch.Tensor]:
        """Only the tail's learnable parameters: BatchNorm statistics stay the pre-trained ones."""
        names = {name for name, _ in self.network.named_parameters()}
        prefixes = self.network.tail_prefixes()
        return {k: v.detach().clone() for k, v in self.network.state_dict().items()
                if k in names and k.startswith(prefixes)}

    def load_tail_state(self, state: dict[str, torch.Tensor]) -> None:
        own = self.tail_state()
        if set(state) != set(own):
            raise ValueError(f"tail parameters differ: missing {sorted(set(own) - set(state))[:3]}, "
                             f"unexpected {sorted(set(state) - set(own))[:3]}")
        self.network.load_state_dict({k: v.float() for k, v in state.items()}, strict=False)

    def train(self, mode: bool = True) -> Backbone:
        """Training never updates BatchNorm statistics: batches of place pairs are not i.i.d. images."""
        super().train(mode)
        for module in self.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.eval()
        return self

    def freeze_trunk(self) -> None:
        tail = {id(p) for p in self.tail_parameters()}
        for p in self.parameters():
            p.requires_grad_(id(p) in tail)


def file_digest(path: Path) -> str:
    h = hashlib.blake2b(digest_size=8)
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def build_backbone(config: BackboneConfig = BackboneConfig()) -> Backbone:
    """The backbone with its pre-trained weights (ImageNet from the wheel, or the user's Endo-FM file)."""
    if config.name in EFFICIENTNETS:
        network = load_imagenet(config.name)
        weights_id = f"imagenet:{weight_path(config.name).name}"
    elif config.name == "endofm":
        from colonslam.features.endofm import ENDOFM_SOURCE, load_endofm

        if not config.endofm_weights:
            raise ConfigError(None, f"the endofm backbone needs endofm_weights=<path to the Endo-FM checkpoint>; "
                                    f"get it from {ENDOFM_SOURCE}")
        network = load_endofm(config.endofm_weights)
        if config.input_size not in (None, network.config.image_size):
            raise ConfigError(None, f"endofm expects input_size={network.config.image_size}")
        weights_id = f"endofm:{file_digest(Path(config.endofm_weights))}"
    else:
        raise ConfigError(None, f"unknown backbone {config.name!r} (use one of {', '.join(BACKBONES)})")
    backbone = Backbone(config, network, weights_id)
    backbone.freeze_trunk()
    return backbone.eval()
