"""How well the real lap's motion capture knows roll and pitch: its timing and its marker body against the estimates.

The orientation NEES on the real Go1 lap is in the hundreds (docs/covariance.md, "The real lap"): the estimators
disagree with the motion capture by 1-2° in roll and pitch while their σ is 0.1-0.3°. The recording's reference
has estimated timestamps (±0.1 s, shared/data/README.md) and is the pose of a marker body, not of the base. This
separates the two by what each would leave in the roll/pitch error of an estimate, expressed in the body frame
after the first-pose yaw alignment:

- a constant tilt of the marker body against the base is a constant body-frame error (its mean);
- a clock offset of the reference moves the error with the trot's sway (the std about the mean shrinks at the
  right offset).

It prints, per estimator and per shift of the reference's stamps, the body-frame roll/pitch error's mean and
std over the walk (3-22 s after the first estimate). Run from the repository root with an output folder of
``fgquad run`` / ``fgquad compare`` on the real lap (its ``ground_truth.tum`` and the estimators' TUMs)::

    fgquad run ../shared/data/go1_square/go1_square.mcap --config configs/go1_square.yaml --estimators ekf,graph --out out/real
    python benchmarks/real_lap_reference_attitude.py out/real [--estimators ekf,graph]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fgquad.io import tum

SHIFTS_S = np.round(np.arange(-0.10, 0.201, 0.025), 3)  # added to the reference's stamps [s]
WALK_S = (3.0, 22.0)  # after the first estimate: the trot, not the standing start or the lying end [s]


def read_tum(path: Path) -> tuple[np.ndarray, Rotation]:
    """Stamps [s] and orientations of a TUM file (``fgquad.io.tum.read_tum``)."""
    traj = tum.read_tum(path)
    return traj.timestamps_s, Rotation.from_quat(traj.orientations_quat_xyzw)


def body_errors(t_est: np.ndarray, R_est: Rotation, truth: Slerp, shift_s: float) -> np.ndarray:
    """Roll/pitch components [°] of R_estᵀ R_ref (body frame) over the walk, after the first-pose yaw alignment."""
    R_ref = truth(t_est + shift_s)
    yaw = R_ref[0].as_euler("ZYX")[0] - R_est[0].as_euler("ZYX")[0]
    aligned = Rotation.from_euler("z", yaw) * R_est
    e = np.degrees((aligned.inv() * R_ref).as_rotvec()[:, :2])
    since = t_est - t_est[0]
    return e[(since > WALK_S[0]) & (since < WALK_S[1])]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path, help="an output folder of fgquad run/compare on the real lap")
    ap.add_argument("--estimators", default="ekf,graph")
    args = ap.parse_args()
    t_ref, R_ref = read_tum(args.run_dir / "ground_truth.tum")
    truth = Slerp(t_ref, R_ref)
    margin = float(np.max(np.abs(SHIFTS_S))) + 1e-3
    for name in args.estimators.split(","):
        t, R = read_tum(args.run_dir / f"{name}.tum")
        keep = (t > t_ref[0] + margin) & (t < t_ref[-1] - margin)
        t, R = t[keep], R[keep]
        print(f"{name}: body-frame roll / pitch error over the walk [°] (mean, std about it) against a shift of the reference's stamps")
        best = None
        for shift in SHIFTS_S:
            e = body_errors(t, R, truth, shift)
            mean, std = e.mean(axis=0), e.std(axis=0)
            rms = float(np.sqrt(np.mean(e**2)))
            best = min(best or (rms, shift), (rms, shift))
            print(f"  {shift:+.3f} s: mean {mean[0]:+5.2f} {mean[1]:+5.2f}  std {std[0]:4.2f} {std[1]:4.2f}  rms {rms:4.2f}")
        print(f"  least rms at {best[1]:+.3f} s: {best[0]:.2f}°")


if __name__ == "__main__":
    main()
