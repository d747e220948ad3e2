"""Figures: the paper's Fig. 3 (the metric SLAM's linear chain beside the topological graph) and
precision/recall sweeps. Matplotlib's object API only (no pyplot state); PNG via Agg.
"""

from __future__ import annotations

import math
from pathlib import Path

import networkx as nx
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from colonslam.evaluation.metrics import Evaluation
from colonslam.io.atomic import atomic_path
from colonslam.topo.map import TopologicalMap

OUTCOME_COLORS = {"TP": "#2ca02c", "FP": "#d62728", "FN": "#ff7f0e", "TN": "#444444"}
OUTCOME_NAMES = {"TP": "correct localization (TP)", "FP": "false localization (FP)",
                 "FN": "missed revisit (FN)", "TN": "new place (TN)"}


def node_colors(num_nodes: int) -> np.ndarray:
    """Distinct, repeatable colours per node (golden-angle hues)."""
    from matplotlib.colors import hsv_to_rgb

    hues = (np.arange(num_nodes) * 0.618033988749895) % 1.0
    sat = 0.55 + 0.35 * ((np.arange(num_nodes) // 7) % 2)
    return hsv_to_rgb(np.stack([hues, sat, np.full(num_nodes, 0.9)], axis=1))


def chain_positions(num_submaps: int, per_row: int = 20) -> np.ndarray:
    """A snake layout for the linear chain: left to right, then right to left on the next row."""
    rows, cols = np.divmod(np.arange(num_submaps), per_row)
    cols = np.where(rows % 2 == 1, per_row - 1 - cols, cols)
    return np.stack([cols, -rows * 1.6], axis=1).astype(float)


def graph_layout(tmap: TopologicalMap, seed: int = 0) -> dict[int, np.ndarray]:
    """Force-directed and seeded (repeatable); networkx's dense solver needs no scipy below 500 nodes."""
    graph = tmap.graph
    if graph.number_of_nodes() == 0:
        return {}
    if graph.number_of_nodes() >= 500:
        return nx.circular_layout(graph)
    return nx.spring_layout(graph, seed=seed, iterations=300, k=1.2 / math.sqrt(graph.number_of_nodes()))


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=fig.dpi, format="png")
    return path


def plot_chain_and_graph(tmap: TopologicalMap, path: str | Path, evaluation: Evaluation | None = None,
                         title: str | None = None) -> Path:
    """Top: submaps in time order (the metric SLAM's view), filled with their node's colour and
    ringed by outcome. Bottom: the topological graph, node size by submap count, red ring when a
    node holds a false localization."""
    order = [d.submap for d in tmap.decisions if d.node is not None]
    num = len(order)
    per_row = max(10, min(25, int(math.ceil(math.sqrt(num * 3))))) if num else 10
    pos = chain_positions(num, per_row)
    colors = node_colors(max(1, len(tmap.nodes)))
    rows = int(math.ceil(num / per_row)) if num else 1
    fig = Figure(figsize=(11, 3.2 + 0.55 * rows + 5.5), dpi=110)
    top, bottom = fig.subplots(2, 1, gridspec_kw={"height_ratios": [0.6 + 0.55 * rows, 5.5]})
    top.plot(pos[:, 0], pos[:, 1], color="#bbbbbb", lw=1.2, zorder=1)
    for i, submap in enumerate(order):
        node = tmap.node_of(submap)
        outcome = evaluation.outcome.get(submap) if evaluation else None
        ring = OUTCOME_COLORS.get(outcome, "#444444")
        top.scatter(*pos[i], s=170, color=colors[node], edgecolors=ring, linewidths=2.6 if outcome in ("TP", "FP", "FN")
                    else 0.8, zorder=2)
        top.annotate(str(submap), pos[i], ha="center", va="center", fontsize=6, zorder=3)
    top.set_title("Metric SLAM: submaps in time order (fill = topological node)", fontsize=9)
    top.set_axis_off()
    top.margins(0.03, 0.25)
    layout = graph_layout(tmap)
    false_nodes = set(evaluation.false_localizations(tmap.nodes)) if evaluation else set()
    for a, b in tmap.edges:
        (xa, ya), (xb, yb) = layout[a], layout[b]
        bottom.plot([xa, xb], [ya, yb], color="#999999", lw=1.0, zorder=1)
    for node, members in enumerate(tmap.nodes):
        x, y = layout[node]
        bottom.scatter(x, y, s=90 + 70 * len(members), color=colors[node],
                       edgecolors="#d62728" if node in false_nodes else "#333333",
                       linewidths=2.6 if node in false_nodes else 0.8, zorder=2)
        bottom.annotate(str(node), (x, y), ha="center", va="center", fontsize=7, zorder=3)
    bottom.set_title(f"Topological map: {len(tmap.nodes)} nodes, {len(tmap.edges)} traversability edges "
                     f"(size = submaps per node)", fontsize=9)
    bottom.set_axis_off()
    bottom.margins(0.08)
    if evaluation is not None:
        handles = [Line2D([], [], marker="o", ls="", markerfacecolor="white", markeredgecolor=c, markeredgewidth=2.4,
                          markersize=9, label=OUTCOME_NAMES[k]) for k, c in OUTCOME_COLORS.items()]
        fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=7, frameon=False)
        summary = evaluation.summary()
        extra = (f"P {summary['precision']:.2f}  R {summary['recall']:.2f}  F0.5 {summary['f05']:.2f}  "
                 f"(TP {summary['TP']}, FP {summary['FP']}, FN {summary['FN']})")
        title = f"{title}   {extra}" if title else extra
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.03 if evaluation is not None else 0, 1, 1))
    return _save(fig, path)


def plot_pr_curves(curves: dict[str, list[tuple[float, float, float]]], path: str | Path,
                   marks: dict[str, float] | None = None, title: str = "Precision / recall over th_sim") -> Path:
    """``curves``: label -> [(threshold, precision, recall)]; ``marks``: label -> threshold to circle."""
    fig = Figure(figsize=(6.4, 5.2), dpi=110)
    ax = fig.subplots()
    for label, points in curves.items():
        points = [p for p in points if not (math.isnan(p[1]) or math.isnan(p[2]))]
        if not points:
            continue
        thresholds, precision, recall = map(np.array, zip(*points))
        line, = ax.plot(recall, precision, marker=".", lw=1.3, label=label)
        if marks and label in marks:
            i = int(np.argmin(np.abs(thresholds - marks[label])))
            ax.scatter(recall[i], precision[i], s=90, facecolors="none", edgecolors=line.get_color(), lw=2, zorder=3)
            ax.annotate(f"th={thresholds[i]:.3g}", (recall[i], precision[i]), textcoords="offset points",
                        xytext=(6, -12), fontsize=7, color=line.get_color())
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return _save(fig, path)
