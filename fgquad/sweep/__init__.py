"""``fgquad sweep``: a grid of simulated scenarios and real logs, every cell run and scored on Dask.

``load_grid`` reads and expands a grid file (grid.py), ``run_sweep`` runs it (run.py) on the
engine (engine.py), each cell's job in cell.py; table.py and plots.py write the results.
"""

from fgquad.sweep.grid import CellSpec, Grid, GridError, load_grid
from fgquad.sweep.run import SweepResult, run_sweep

__all__ = ["CellSpec", "Grid", "GridError", "SweepResult", "load_grid", "run_sweep"]
