"""Simulation: MJX models of a hand in a scene and the simulated grasp check (REFERENCE.md §5)."""

from trojax.sim.build import PROTOCOLS, Sim, SimOptions, build_sim, mjcf
from trojax.sim.check import (REASONS, GraspReport, check_grasps, compile_check, reference_check,
                              reference_check_grasps, reference_check_scenes)
from trojax.sim.closing import closing_scores, closing_signs, protocol_targets
from trojax.sim.metrics import diversity_pca, diversity_std, grasp_vectors

__all__ = ["PROTOCOLS", "REASONS", "GraspReport", "Sim", "SimOptions", "build_sim", "check_grasps",
           "closing_scores", "closing_signs", "compile_check", "diversity_pca", "diversity_std", "grasp_vectors",
           "mjcf",
           "protocol_targets", "reference_check", "reference_check_grasps",
           "reference_check_scenes"]
