"""Honest covariances: the position and orientation NEES of ``ekf`` and ``graph`` on simulated laps.

The NEES is ``fgquad.eval.metrics``' (after the first-pose alignment, 3 dof each; 3 when the
covariance is honest). Issue 13's band is [1.5, 6]. One log gives one realisation of the
unobservable drifts (the heading's above all), so the test takes the mean over three cells.
"""

from __future__ import annotations

import statistics

import pytest
from conftest import CONFIGS, simulate_and_score

from fgquad.sweep import load_grid
from fgquad.sweep.cell import cell_config

CELLS = ("go1-trot-slow-seed0", "go1-trot-medium-seed0", "go1-trot-fast-seed0")


@pytest.fixture(scope="module")
def nees(tmp_path_factory) -> dict[str, dict[str, list[float]]]:
    """The standard sweep's Go1 trot cells (one lap of the 2 m square at 0.2, 0.35 and 0.6 m/s, seed 0)."""
    specs = {spec.name: spec for spec in load_grid(CONFIGS / "sweeps" / "standard.yaml").cells}
    out: dict[str, dict[str, list[float]]] = {"ekf": {"position": [], "orientation": []}, "graph": {"position": [], "orientation": []}}
    for name in CELLS:
        metrics = simulate_and_score(cell_config(specs[name]), tmp_path_factory.mktemp(name) / f"{name}.mcap", label=name)
        for estimator, per_kind in out.items():
            for kind, values in per_kind.items():
                values.append(metrics["estimators"][estimator]["nees"][kind])
    print(out)
    return out


# measured (position / orientation per cell, slow, medium, fast), means in brackets:
#   at 17a1f3f:  ekf   2.97 2.30 2.51 / 2.53 5.76 1.95    graph 4.43 1.20 1.67 / 2.75 5.30 1.89
#   at 9a81ed2:  ekf   2.57 2.47 1.47 (2.17) / 2.60 5.57 1.95 (3.37)    graph 3.17 1.37 1.81 (2.12) / 2.74 5.29 1.86 (3.30)
#   (the ekf's lever-arm fix and the graph's gap bridge made both more accurate; the covariances did not shrink)
# With the ekf's old 1 cm initial position sigma (a floor under every position sigma, where the
# first-pose alignment starts the error at zero) the position means were 0.94 (ekf) and 1.10 (graph).
@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["ekf", "graph"])
@pytest.mark.parametrize("kind", ["position", "orientation"])
def test_the_mean_nees_on_three_go1_laps_is_in_the_honest_band(nees, estimator, kind):
    values = nees[estimator][kind]
    assert 1.5 <= statistics.mean(values) <= 6.0, (estimator, kind, values)
