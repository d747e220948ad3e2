"""An ensemble of heads on one backbone, folded into a single wider MLP.

Heads trained from scratch with different seeds disagree a lot in the loop (three seeds of one
recipe spread the real-frame AUC over 0.79-0.86): each is one draw from a noisy recipe. The mean
of their logits is one MLP again: the first layers stacked, the hidden layers block-diagonal, the
last layer averaged. So the folded head loads, scores and calibrates as any checkpoint does, with
no ensemble code at run time; it costs K times the head's (small) share of the scoring. The shipped
checkpoint is such a fold; ``bench/ensemble.py`` runs ``ensemble_checkpoint`` from the command line.
"""

from __future__ import annotations

from collections.abc import Sequence as Seq
from pathlib import Path

import torch

from colonslam.errors import ConfigError
from colonslam.features.network import PlaceMLP, head_dims


@torch.no_grad()
def fold_heads(heads: Seq[PlaceMLP]) -> PlaceMLP:
    """One MLP whose logits are the mean of ``heads``' logits (same input size and depth)."""
    dims = [head_dims(h) for h in heads]
    if not heads or any(len(d) != len(dims[0]) or d[0] != dims[0][0] for d in dims):
        raise ValueError("heads to fold need the same input size and depth")
    widths = [dims[0][0], *[sum(d[i] for d in dims) for i in range(1, len(dims[0]) - 1)], 2]
    folded = PlaceMLP(tuple(widths))
    depth = len(widths) - 1
    for i, layer in enumerate(folded.layers):
        layer.weight.zero_()
        layer.bias.zero_()
        row = col = 0
        for head in heads:
            w, b = head.layers[i].weight, head.layers[i].bias
            if i == depth - 1:  # the mean of the logits
                layer.weight[:, col:col + w.shape[1]] = w / len(heads)
                layer.bias += b / len(heads)
            elif i == 0:  # every head reads the same difference
                layer.weight[row:row + w.shape[0]] = w
                layer.bias[row:row + w.shape[0]] = b
            else:  # each head only reads its own hidden units
                layer.weight[row:row + w.shape[0], col:col + w.shape[1]] = w
                layer.bias[row:row + w.shape[0]] = b
            row += w.shape[0]
            col += w.shape[1]
    return folded


def same_backbone(a, b) -> bool:
    """Two checkpoints' backbones are the same network (base weights and fine-tuned tail)."""
    if a.config != b.config or a.weights_id != b.weights_id:
        return False
    sa, sb = a.tail_state(), b.tail_state()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k].float(), sb[k].float()) for k in sa)


def ensemble_checkpoint(paths: Seq[str | Path], val_paths: Seq[Path], out: Path, cache_dir: str | None = None,
                        precision_floor: float | None = None) -> dict:
    """Fold the heads of ``paths`` (one backbone) and calibrate the result in the loop on ``val_paths``."""
    from colonslam.features.checkpoint import load_checkpoint
    from colonslam.training.threshold import recalibrate_network

    networks = [load_checkpoint(p) for p in paths]
    for path, other in zip(paths[1:], networks[1:]):
        if not same_backbone(networks[0].backbone, other.backbone):
            raise ConfigError(path, f"another backbone than {paths[0]}'s; only heads on one backbone fold")
    network = networks[0]
    network.head = fold_heads([n.head for n in networks])
    # every member's data counts as used, so a bench still refuses colons any of them saw
    used = {key: sorted({s for n in networks for s in n.info.get(key, [])}) for key in ("train_seeds", "val_seeds")}
    network.info = dict(network.info) | used | {"ensemble": [
        {"checkpoint": Path(p).name, "seed": n.info.get("config", {}).get("seed"),
         "best_epoch": n.info.get("best_epoch"), "thresholds": n.thresholds} for p, n in zip(paths, networks)]}
    return recalibrate_network(network, val_paths, out, cache_dir, precision_floor)
