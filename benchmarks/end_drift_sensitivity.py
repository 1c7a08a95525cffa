"""How robust the real lap's end drift is, ekf against graph, to settings that should not matter much.

    python benchmarks/end_drift_sensitivity.py [LOG.mcap] [--config FILE]

The lap's end point is limited by heading (see heading_observability.py): the end xy
error is mostly the heading error times the path. Each variant below changes one
setting that a user could reasonably choose either way. None of them is tuned: the
static window's length, the gyro noise density the estimators assume, and the ekf's
flat-terrain option. For each variant the script prints, for ekf and graph, the end xy
error, the end yaw error and the end xy error with the true heading
(``end_xy_heading_corrected_m``). A spread that is large compared with the difference
between the two estimators means that difference is not a property of either.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.datasets import go1_square_log
from fgquad.eval.metrics import evaluate

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "configs" / "go1_square.yaml"
NAMES = ("ekf", "graph")

VARIANTS: dict[str, dict[str, Any]] = {
    "as configured": {},
    "static window 0.8 s": {"init": {"static_window_s": 0.8}},
    "static window 1.2 s": {"init": {"static_window_s": 1.2}},
    "gyro noise x0.5": {"imu_noise": {"gyro_noise": 5.0e-4}},
    "gyro noise x2": {"imu_noise": {"gyro_noise": 2.0e-3}},
    "ekf terrain flat": {"estimators": {"ekf": {"terrain": "flat"}}},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", type=Path, default=None)
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    args = ap.parse_args()
    log = args.log or go1_square_log()
    rows: dict[str, list[tuple[float, float, float]]] = {n: [] for n in NAMES}
    print(f"{'variant':22s}" + "".join(f" | {n + ' end / yaw / true-heading':38s}" for n in NAMES))
    for label, overrides in VARIANTS.items():
        config = load_config(args.config, overrides)
        out = pipeline.run(log, config, list(NAMES), require_ground_truth=True)
        metrics = evaluate(out.truth.trajectory(), {n: out.results[n].trajectory() for n in NAMES}, None, config.eval)
        cells = []
        for n in NAMES:
            m = metrics["estimators"][n]
            row = (m["end_xy_m"], m["end_yaw_deg"], m["end_xy_heading_corrected_m"])
            rows[n].append(row)
            cells.append(f"{row[0]:.3f} m / {row[1]:.2f} deg / {row[2]:.3f} m")
        print(f"{label:22s}" + "".join(f" | {c:38s}" for c in cells), flush=True)
    for n in NAMES:
        r = np.array(rows[n])
        print(f"{n:6s} range: end {r[:, 0].min():.3f}-{r[:, 0].max():.3f} m, yaw {r[:, 1].min():.2f}-{r[:, 1].max():.2f} deg, "
              f"true-heading {r[:, 2].min():.3f}-{r[:, 2].max():.3f} m")


if __name__ == "__main__":
    main()
