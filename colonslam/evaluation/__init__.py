"""Metrics (the paper's precision/recall protocol), ablation tables, PR sweeps, figures."""

from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.evaluation.reuse import evaluate_reuse

__all__ = ["Evaluation", "evaluate_nodes", "evaluate_reuse"]
