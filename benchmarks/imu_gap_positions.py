"""A 2 s IMU gap at every position of the simulated square and of the real Go1 lap.

One gap position says little: what a lost heading costs at the end of a lap depends on
where the lap goes after it. This drops the IMU for ``--duration`` seconds starting at each
position in turn (the joints keep coming: the legs bridge the stall) and scores ``ekf`` and
``graph`` on every log, beside the clean runs. Run from the repository root::

    python benchmarks/imu_gap_positions.py [--duration 2.0] [--estimators ekf,graph]

Takes ~5 minutes on 2 cores. Prints one row per log: ATE and end xy [cm], end yaw [°] and the
orientation NEES per estimator, then the means over the gap positions.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
from pathlib import Path

import numpy as np

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.eval.metrics import evaluate
from fgquad.io.reader import read_summary
from fgquad.sim import simulate
from fgquad.sim.faults import imu_gap

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "go1_square" / "go1_square.mcap"
SIM_CONFIG = ROOT / "configs" / "scenarios" / "default.yaml"
REAL_CONFIG = ROOT / "configs" / "go1_square.yaml"
SHORT = {"sim": {"duration_s": 30.0, "path": {"laps": 1.0}, "imu": {"gyro_noise": 2.0e-4}}}  # tests/test_faults.py's log
SIM_STARTS_S = (4.0, 7.0, 10.0, 13.0, 16.0, 19.0, 22.0)  # after the start of the simulation
REAL_STARTS_S = (4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0)  # after the start of the log (the walk ends at ~22 s)


def _score(log: Path, config: Path, overrides: dict | None, names: list[str]) -> dict[str, dict]:
    cfg = load_config(config, overrides=copy.deepcopy(overrides) if overrides else None)
    out = pipeline.run(log, cfg, names)
    return evaluate(out.truth.trajectory(), {n: r.trajectory() for n, r in out.results.items()}, None, cfg.eval)["estimators"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="gap length [s]")
    ap.add_argument("--estimators", default="ekf,graph")
    args = ap.parse_args()
    names = args.estimators.split(",")
    rows: list[tuple[str, dict[str, dict]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        clean = Path(tmp) / "sim_clean.mcap"
        simulate(load_config(SIM_CONFIG, overrides=copy.deepcopy(SHORT)), clean)
        logs = [("sim clean", clean, SIM_CONFIG, SHORT)]
        for start in SIM_STARTS_S:
            gap = Path(tmp) / f"sim_{start:04.1f}.mcap"
            imu_gap(clean, gap, start_s=start, duration_s=args.duration)
            logs.append((f"sim gap {start:.0f} s", gap, SIM_CONFIG, SHORT))
        if REAL.exists():
            t0 = read_summary(REAL).start_s
            logs.append(("real clean", REAL, REAL_CONFIG, None))
            for start in REAL_STARTS_S:
                gap = Path(tmp) / f"real_{start:04.1f}.mcap"
                imu_gap(REAL, gap, start_s=t0 + start, duration_s=args.duration)
                logs.append((f"real gap {start:.0f} s", gap, REAL_CONFIG, None))
        for label, log, config, overrides in logs:
            rows.append((label, _score(log, config, overrides, names)))
            m = rows[-1][1]
            print(f"{label:16s} " + "  ".join(
                f"{n}: ATE {100 * m[n]['ate_rmse_m']:5.1f} end {100 * m[n]['end_xy_m']:5.1f} cm {m[n]['end_yaw_deg']:5.1f}° "
                f"NEES ori {(m[n].get('nees') or {}).get('orientation') or float('nan'):6.1f}" for n in names), flush=True)
    for kind in ("sim", "real"):
        gaps = [m for label, m in rows if label.startswith(f"{kind} gap")]
        if gaps:
            print(f"{kind} mean over {len(gaps)} gaps: " + "  ".join(
                f"{n}: ATE {100 * np.mean([m[n]['ate_rmse_m'] for m in gaps]):.1f} end "
                f"{100 * np.mean([m[n]['end_xy_m'] for m in gaps]):.1f} cm" for n in names))


if __name__ == "__main__":
    main()
