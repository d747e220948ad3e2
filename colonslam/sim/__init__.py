"""Synthetic colonoscopy: anatomy, appearance, rendering, trajectory, simulated metric SLAM, ground truth."""
