"""Topological map, scoring, priors, the ColonSLAM loop, map reuse (no torch imported here)."""

from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import Decision, TopologicalMap, export_graphml, load_map, replay, save_map
from colonslam.topo.reuse import localize
from colonslam.topo.settings import Settings, resolve_settings
from colonslam.topo.slam import ColonSLAM

__all__ = ["ColonSLAM", "Decision", "SLAMConfig", "Settings", "TopologicalMap", "export_graphml", "load_map",
           "localize", "replay", "resolve_settings", "save_map"]
