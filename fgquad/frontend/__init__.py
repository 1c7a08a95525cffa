"""Causal per-measurement processing between the reader and the estimators (initialisation, contact detection, kinematics)."""
