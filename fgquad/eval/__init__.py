"""Evaluation: trajectories, metrics (paper eq. 4/5, ATE/RPE as evo), plots and reports."""
