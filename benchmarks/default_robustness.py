"""Library defaults on the real Go1 lap, and each documented noise setting x10 and /10.

The issue's target: with the library defaults (only the robot's foot thresholds and the
static window from ``configs/go1_square.yaml``) every estimator is within 1.5x of its
tuned ATE, and no setting within a factor of 10 of its default makes an estimator end
worse than ``kin``. One setting at a time (not every combination). Run from the
repository root::

    python benchmarks/default_robustness.py [--estimators ekf,graph] [--log PATH]

Takes ~5 minutes on 2 cores. Prints one row per variant: ATE and end xy per estimator.
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.eval.metrics import evaluate

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT.parent / "shared" / "data" / "go1_square" / "go1_square.mcap"

# what a new user keeps from configs/go1_square.yaml: the foot thresholds (raw Go1 counts) and the static window
BASE = {
    "robot": {"feet": [
        {"name": "FL", "frame": "FL_foot", "force": {"threshold_on": 80.0, "threshold_off": 40.0}},
        {"name": "FR", "frame": "FR_foot", "force": {"threshold_on": 45.0, "threshold_off": 20.0}},
        {"name": "RL", "frame": "RL_foot", "force": {"threshold_on": 80.0, "threshold_off": 40.0}},
        {"name": "RR", "frame": "RR_foot", "force": {"threshold_on": 80.0, "threshold_off": 40.0}},
    ]},
    "init": {"static_window_s": 1.0},
}

# (section, key) of the documented noise and threshold settings
SETTINGS = [
    ("leg_odometry", "velocity_floor_mps"),
    ("leg_odometry", "encoder_sigma_rad"),
    ("leg_odometry", "gyro_sigma_radps"),
    ("imu_noise", "gyro_noise"),
    ("imu_noise", "accel_noise"),
    ("imu_noise", "gyro_bias_rw"),
    ("imu_noise", "accel_bias_rw"),
    ("estimators.ekf", "slip_speed_mps"),
    ("estimators.ekf", "leg_noise_scale"),
    ("estimators.ekf", "standstill_speed_mps"),
]


def _override(section: str, key: str, value: float) -> dict:
    out = copy.deepcopy(BASE)
    node = out
    for part in section.split("."):
        node = node.setdefault(part, {})
    node[key] = value
    return out


def _default(section: str, key: str) -> float:
    node = load_config().model_dump()
    for part in section.split("."):
        node = node[part]
    return float(node[key])


def _score(log: Path, overrides: dict, names: list[str]) -> dict:
    cfg = load_config(overrides=overrides)
    out = pipeline.run(log, cfg, names)
    return evaluate(out.truth.trajectory(), {n: r.trajectory() for n, r in out.results.items()}, None, cfg.eval)["estimators"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimators", default="ekf,graph")
    ap.add_argument("--log", default=str(LOG))
    args = ap.parse_args()
    names = args.estimators.split(",")
    log = Path(args.log)
    ref = _score(log, BASE, names + ["kin"])
    kin_end = ref["kin"]["end_xy_m"]
    print(f"kin (defaults): ATE {ref['kin']['ate_rmse_m']:.3f} m, end {kin_end:.3f} m")
    print("| variant | " + " | ".join(f"{n} ATE [m] | {n} end [m]" for n in names) + " | worse than kin |")
    print("|---|" + "---|---|" * len(names) + "---|")

    def row(label: str, m: dict) -> None:
        worse = [n for n in names if m[n].get("end_xy_m", float("inf")) > kin_end]
        cells = " | ".join(f"{m[n].get('ate_rmse_m', float('nan')):.3f} | {m[n].get('end_xy_m', float('nan')):.3f}" for n in names)
        print(f"| {label} | {cells} | {', '.join(worse) or '-'} |", flush=True)

    row("library defaults", ref)
    for section, key in SETTINGS:
        d = _default(section, key)
        for factor in (0.1, 10.0):
            row(f"{key} x{factor:g} ({d * factor:.3g})", _score(log, _override(section, key, d * factor), names))


if __name__ == "__main__":
    main()
