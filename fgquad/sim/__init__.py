"""Simulator: a kinematic trotting legged robot written as an MCAP log with ground truth."""

from fgquad.sim.simulator import SimSummary, Simulator, simulate

__all__ = ["SimSummary", "Simulator", "simulate"]
