"""Topological map, scoring, priors, the ColonSLAM loop, map reuse."""

from colonslam.topo.map import Decision, TopologicalMap, load_map, replay, save_map

__all__ = ["Decision", "TopologicalMap", "load_map", "replay", "save_map"]
