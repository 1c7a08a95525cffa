"""A 2 s IMU gap off the scored configs, with and without the legs' learnt yaw offset.

``benchmarks/imu_gap_positions.py`` scores the real lap with ``configs/go1_square.yaml`` and
the Go1's default square. This runs the same kind of gap where nothing was chosen: the real
lap with the library defaults (``benchmarks/default_robustness.py``'s base), and the held-out
simulated robots' default squares (30 s, one lap), each with ``frontend.learn_leg_yaw_bias``
on and off. Run from the repository root::

    python benchmarks/imu_gap_held_out.py [real] [go2,hyq,a1]

Takes ~4 minutes for both on one core. Prints ATE and end xy [cm] of the ``ekf`` per log, the
offset taken out at the end of the run, and the means over the gap positions.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
from pathlib import Path

import numpy as np
from default_robustness import BASE  # this script's folder is on sys.path
from imu_gap_positions import REAL, REAL_STARTS_S  # the same real lap and gap positions

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.eval.metrics import evaluate
from fgquad.io.reader import read_summary
from fgquad.sim import simulate
from fgquad.sim.faults import imu_gap

ROOT = Path(__file__).resolve().parents[1]
SIM_STARTS_S = (7.0, 13.0, 19.0)
SHORT = {"sim": {"duration_s": 30.0, "path": {"laps": 1.0}}}


def _score(log: Path, config: Path | None, overrides: dict, learn: bool) -> tuple[float, float, float]:
    overrides = copy.deepcopy(overrides)
    overrides.setdefault("frontend", {})["learn_leg_yaw_bias"] = learn
    cfg = load_config(config, overrides=overrides)
    out = pipeline.run(log, cfg, ["ekf"])
    m = evaluate(out.truth.trajectory(), {"ekf": out.results["ekf"].trajectory()}, None, cfg.eval)["estimators"]["ekf"]
    return 100 * m["ate_rmse_m"], 100 * m["end_xy_m"], out.results["ekf"].summary.get("leg_yaw_offset_taken_dps", 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", nargs="*", default=["real", "go2,hyq,a1"], help="'real' and/or comma-separated robots")
    args = ap.parse_args()
    groups: list[tuple[str, list[tuple[str, Path, Path | None, dict]]]] = []
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        for what in args.what:
            if what == "real":
                t0 = read_summary(REAL).start_s
                logs = [("clean", REAL)]
                for start in REAL_STARTS_S:
                    imu_gap(REAL, tmp / f"real_{start:04.1f}.mcap", start_s=t0 + start, duration_s=2.0)
                    logs.append((f"gap {start:.0f} s", tmp / f"real_{start:04.1f}.mcap"))
                groups.append(("real, library defaults", [(label, log, None, BASE) for label, log in logs]))
                continue
            for robot in what.split(","):
                scenario = ROOT / "configs" / "scenarios" / f"default_{robot}.yaml"
                clean = tmp / f"{robot}.mcap"
                simulate(load_config(scenario, overrides=copy.deepcopy(SHORT)), clean)
                logs = [("clean", clean)]
                for start in SIM_STARTS_S:
                    imu_gap(clean, tmp / f"{robot}_{start:04.1f}.mcap", start_s=start, duration_s=2.0)
                    logs.append((f"gap {start:.0f} s", tmp / f"{robot}_{start:04.1f}.mcap"))
                groups.append((f"{robot}, simulated", [(label, log, scenario, SHORT) for label, log in logs]))
        for name, logs in groups:
            gaps = []
            for label, log, config, overrides in logs:
                on, off = _score(log, config, overrides, True), _score(log, config, overrides, False)
                if label != "clean":
                    gaps.append((on, off))
                print(f"{name:24s} {label:9s} with: ATE {on[0]:5.1f} end {on[1]:5.1f} cm (taken {on[2]:+.2f}°/s)"
                      f"   without: ATE {off[0]:5.1f} end {off[1]:5.1f} cm", flush=True)
            print(f"{name}: mean over {len(gaps)} gaps with: ATE {np.mean([g[0][0] for g in gaps]):.1f} end "
                  f"{np.mean([g[0][1] for g in gaps]):.1f} cm   without: ATE {np.mean([g[1][0] for g in gaps]):.1f} end "
                  f"{np.mean([g[1][1] for g in gaps]):.1f} cm", flush=True)


if __name__ == "__main__":
    main()
