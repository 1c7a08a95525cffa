"""How well the real Go1 lap's heading can be known from its IMU and legs alone.

    python benchmarks/heading_observability.py [LOG.mcap] [--config FILE]

Two measurements, both needing no mocap timing in the middle of the lap (the data
README: the mocap stamps are estimated; the static start and end are what to trust):

* gyro only: the base yaw integrated from the raw gyro less the initialiser's bias
  (the sway-corrected one every estimator starts from), from the end of initialisation
  to the end of the log, against the mocap's yaw change over the same span. The error
  is then read two ways: as a gyro scale error (error / angle turned) or as a constant
  bias error (error / duration); the end points alone cannot tell them apart;
* legs: for every interval in which a diagonal pair of feet is well loaded (the ``kin``
  stance thresholds), the yaw the pair's foot-to-foot vector says the base turned,
  against the gyro's over the same interval. If the legs measured yaw better than the
  gyro drifts, the per-stance disagreement would be small and unbiased; its mean and
  spread say how much heading information the stance feet carry.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fgquad.config import load_config
from fgquad.datasets import go1_square_log
from fgquad.estimators.base import load_all
from fgquad.estimators.kin import _threshold_detector
from fgquad.io.reader import LogReader
from fgquad.measurements import FootForce, GroundTruthPose, ImuSample, JointState
from fgquad.robot import load_robot

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "configs" / "go1_square.yaml"
DIAGONALS = (("FL", "RR"), ("FR", "RL"))
TRIM = 3  # joint samples left out at each end of a stance interval (touchdown, lift-off)
MIN_SAMPLES = 20


def _read(log: Path, config_path: Path) -> dict:
    config = load_config(config_path)
    load_all()
    robot = load_robot(config.robot)
    from fgquad.frontend.frontend import make_frontend

    front = make_frontend(config, robot)  # fed until its initialiser is done: the bias every estimator starts from
    imu_t, imu_w, js_t, feet, gt_t, gt_q = [], [], [], [], [], []
    force: dict[str, list[tuple[float, float]]] = {f: [] for f in robot.foot_names}
    for m in LogReader(log, config.topics, robot.foot_names):
        if isinstance(m, GroundTruthPose):
            gt_t.append(m.stamp_s)
            gt_q.append(m.world_q_body_xyzw)
            continue
        if not front.started:
            front.process(m)
        if isinstance(m, ImuSample):
            imu_t.append(m.stamp_s)
            imu_w.append(m.imu_omega)
        elif isinstance(m, JointState):
            js_t.append(m.stamp_s)
            feet.append(robot.base_p_feet(robot.q_from_named(m.names, m.positions)))
        elif isinstance(m, FootForce):
            force[m.foot].append((m.stamp_s, m.value))
    init = front.initializer.result
    well_loaded = _threshold_detector(config.robot.feet, config.estimators.kin.stance_thresholds).on  # kin's, robot foot order
    return {
        "imu_t": np.array(imu_t), "base_w": np.array(imu_w) @ front.base_R_imu.T, "bias": front.base_R_imu @ init.imu_gyro_bias,
        "init_s": init.stamp_s, "js_t": np.array(js_t), "feet": np.array(feet), "names": list(robot.foot_names),
        "force": {f: np.array(v) for f, v in force.items()}, "on": dict(zip(robot.foot_names, well_loaded)),
        "gt": Slerp(np.array(gt_t), Rotation.from_quat(np.array(gt_q))), "gt_t": np.array(gt_t),
    }  # fmt: skip


def _gyro_rotation(d: dict, t0: float, t1: float) -> Rotation:
    """base(t0)_R_base(t1) from the bias-corrected gyro (sample-and-hold, as the estimators' mean-value step)."""
    t, w = d["imu_t"], d["base_w"] - d["bias"]
    k = np.where((t >= t0) & (t <= t1))[0]
    if len(k) < 2:
        return Rotation.identity()
    steps = Rotation.from_rotvec(w[k[:-1]] * np.diff(t[k])[:, None])
    r = Rotation.identity()
    for s in steps:
        r = r * s
    return r


def _yaw(v: np.ndarray) -> float:
    return float(np.arctan2(v[1], v[0]))


def gyro_only(d: dict) -> None:
    t0, t1 = d["init_s"], min(d["imu_t"][-1], d["gt_t"][-1])
    r_gyro = d["gt"](t0) * _gyro_rotation(d, t0, t1)
    ts = np.linspace(t0, t1, 2000)
    yaw_ref = np.unwrap(d["gt"](ts).as_euler("xyz")[:, 2])
    turned = np.rad2deg(yaw_ref[-1] - yaw_ref[0])
    err = np.rad2deg(r_gyro.as_euler("xyz")[2] - d["gt"](t1).as_euler("xyz")[2])
    err = (err + 180.0) % 360.0 - 180.0
    print(f"gyro only, {t1 - t0:.1f} s from the end of initialisation (bias {np.round(d['bias'] * 1e4, 2)} e-4 rad/s):")
    print(f"  yaw error at the end {err:+.2f} deg over {turned:.0f} deg turned")
    print(f"  = a gyro scale error of {100 * err / turned:+.2f} %, or a constant bias error of {np.deg2rad(err) / (t1 - t0):+.2e} rad/s")


def legs(d: dict) -> None:
    jt, names = d["js_t"], d["names"]
    loaded = np.column_stack([np.interp(jt, d["force"][f][:, 0], d["force"][f][:, 1]) > d["on"][f] for f in names])
    rows = []
    for a_name, b_name in DIAGONALS:
        a, b = names.index(a_name), names.index(b_name)
        both = loaded[:, a] & loaded[:, b]
        edges = np.flatnonzero(np.diff(np.r_[0, both.astype(int), 0]))
        for s, e in zip(edges[::2], edges[1::2]):  # [s, e) runs of both loaded
            i0, i1 = s + TRIM, e - 1 - TRIM
            if i1 - i0 < MIN_SAMPLES or jt[i0] < d["init_s"] or jt[i1] > d["gt_t"][-1]:
                continue
            d0, d1 = d["feet"][i0, a] - d["feet"][i0, b], d["feet"][i1, a] - d["feet"][i1, b]
            r0 = d["gt"](jt[i0])  # only levels the vectors: the tilt, not the mocap yaw, matters here
            r1 = r0 * _gyro_rotation(d, jt[i0], jt[i1])
            kin_minus_gyro = _yaw(r0.apply(d0)) - _yaw(r1.apply(d1))
            turned = (r0.inv() * r1).as_rotvec()[2]
            rows.append((np.rad2deg(np.angle(np.exp(1j * kin_minus_gyro))), np.rad2deg(turned), jt[i1] - jt[i0]))
    r = np.array(rows)
    turning = np.abs(r[:, 1]) > 2.0
    print(f"legs: {len(r)} diagonal stances (mean {r[:, 2].mean() * 1e3:.0f} ms), kinematic minus gyro yaw per stance:")
    print(f"  mean {r[:, 0].mean():+.3f} deg, std {r[:, 0].std():.3f} deg, median {np.median(r[:, 0]):+.3f} deg, sum {r[:, 0].sum():+.1f} deg")
    print(f"  turning (> 2 deg, n={turning.sum()}): mean {r[turning, 0].mean():+.3f} deg; straight: mean {r[~turning, 0].mean():+.3f} deg")
    print(f"  random part alone over the lap: {r[:, 0].std() * np.sqrt(len(r)):.1f} deg (std x sqrt(n))")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", type=Path, default=None)
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    args = ap.parse_args()
    d = _read(args.log or go1_square_log(), args.config)
    gyro_only(d)
    legs(d)


if __name__ == "__main__":
    main()
