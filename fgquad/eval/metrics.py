"""Trajectory metrics: evo's ATE/RPE, the paper's RMSE (eq. 4) and DDT (eq. 5), end drift.

Every metric scores the pose pairs found by ``association.associate`` (evo's
``nearest_time`` sync, ``max_diff_s`` = evo's ``--t_max_diff``):

- ``ate``: translation error after an SE(3) Umeyama alignment of the associated
  positions, RMSE and max [m] -- ``evo_ape tum REF EST -a``.
- ``rpe``: translation error of relative poses over segments of ``delta_m`` metres of the
  estimate's own path, consecutive pairs -- ``evo_rpe tum REF EST --delta 1 --delta_unit m``.
  The translation RPE does not change under a rigid alignment, so none is applied (as
  evo_rpe without ``-a``). ``rpe_trans_pct`` in metrics.json is its RMSE / delta x 100.
- ``velocity_errors`` (eq. 4): |world_v_est rotated by the first-pose yaw alignment − world_v_ref| [m/s].
  A reference without velocities is differentiated (central differences on its own
  stamps, then a centred moving average over ``smoothing_s``).
- ``rpy_errors`` (eq. 4): per-axis ZYX Euler angles (roll, pitch, yaw) of the
  estimate, aligned by the first-pose yaw alignment, minus the reference's, wrapped to
  ±180° [deg]. Orientation and velocity use the 4-DoF (translation + yaw) alignment,
  not the ATE's SE(3) one: roll and pitch are observable from gravity, and an SE(3)
  fit to a drifting position track would tilt them by an arbitrary amount.
- ``end_drift``: the estimate's first associated pose is put on the reference's by
  translation + yaw only (roll/pitch are observable from gravity); the error at the last
  associated pose gives ``end_xy_m``, the DDT per axis (eq. 5: |error on the axis| /
  distance travelled x 100) and ``end_xy_pct``. ``end_yaw_deg`` is
  |wrap((yaw_est_end − yaw_est_0) − (yaw_ref_end − yaw_ref_0))|, which a constant
  marker-to-base rotation does not change. ``end_xy_heading_corrected_m`` splits the
  end error: the same end error had the estimate's heading followed the reference's at
  every step (``heading_corrected_end_xy``), i.e. the part the translation (legs, speed,
  side slip) made; the rest is the heading's (gyro), which proprioception cannot observe.

Distance travelled (path length) is that of the reference in the horizontal plane,
after a centred moving average of ``smoothing_s`` (0.1 s) over its positions: mocap
noise and the trunk's vertical motion (standing up, lying down, gait bobbing) are not
travel. For the go1_square lap this gives 12.27 m.

NaN policy: non-finite estimate poses are dropped and counted (``Result.n_dropped_nonfinite``,
a warning is logged); more than 1 % of them is an ``EvalError`` (the estimator diverged).
Metrics that cannot be computed for an estimate (no velocity output, less than
``delta_m`` of travel for the RPE, no travel for DDT) are ``None`` in ``evaluate``'s
output (``null`` in metrics.json).

Failed estimators: an estimate that cannot be scored at all (no output, diverged, no
overlap with the reference, fewer than ``MIN_ASSOCIATED_POSES`` pairs, positions that do
not determine the alignment) does not stop the others. ``evaluate`` leaves it out of
``"estimators"`` (whose entries all have the DESIGN keys) and names it with the reason
under a top-level ``"failed": {name: reason}`` (``{}`` when every estimate was scored).
Only when no estimate can be scored is ``evaluate`` an ``EvalError``.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from fgquad.config import EvalConfig
from fgquad.errors import EvalError
from fgquad.eval.alignment import Alignment, first_pose_yaw_alignment, umeyama_alignment, yaw_rad
from fgquad.eval.association import Association, associate, finite_pose_mask, subset
from fgquad.trajectory import Trajectory

log = logging.getLogger(__name__)

DEFAULT_SMOOTHING_S = 0.1
AXES = ("x", "y", "z")
RPY = ("roll", "pitch", "yaw")


@dataclass(frozen=True)
class Result:
    """One metric's per-pair errors and their statistics (the fields of evo's ``Result.stats``).

    Attributes:
        name: e.g. ``"ate"``, ``"rpe"``, ``"velocity"``, ``"roll"``.
        unit: ``"m"``, ``"m/s"``, ``"deg"``.
        errors: (K,) error per pose pair.
        timestamps_s: (K,) estimate stamp of each pair (the end of the segment for RPE).
        alignment: the alignment the errors were computed after, if any.
        n_pairs: associated pose pairs the metric was computed from.
        n_dropped_nonfinite: estimate poses dropped for NaN/Inf.
    """

    name: str
    unit: str
    errors: np.ndarray
    timestamps_s: np.ndarray
    alignment: Alignment | None = None
    n_pairs: int = 0
    n_dropped_nonfinite: int = 0

    @property
    def rmse(self) -> float:
        return float(np.sqrt(np.mean(np.square(self.errors))))

    @property
    def max(self) -> float:
        return float(np.max(self.errors))

    @property
    def mean(self) -> float:
        return float(np.mean(self.errors))

    @property
    def median(self) -> float:
        return float(np.median(self.errors))

    @property
    def std(self) -> float:
        return float(np.std(self.errors))

    def stats(self) -> dict[str, float]:
        """rmse, mean, median, std, min, max, sse -- the keys of evo's result stats."""
        e = self.errors
        return {
            "rmse": self.rmse,
            "mean": self.mean,
            "median": self.median,
            "std": self.std,
            "min": float(np.min(e)),
            "max": self.max,
            "sse": float(np.sum(np.square(e))),
        }


@dataclass(frozen=True)
class EndDrift:
    """Error at the last associated pose after aligning the first one (translation + yaw).

    Attributes:
        error_xyz_m: (3,) estimate − reference position at the end [m].
        yaw_error_deg: signed, wrapped (yaw_est_end − yaw_est_0) − (yaw_ref_end − yaw_ref_0) [deg].
        distance_m: reference distance travelled between the first and last pair [m].
        heading_corrected_error_xy_m: (2,) the end xy error had the estimate's heading
            followed the reference's: each step of the estimate's path turned by the yaw
            error at that step (:func:`heading_corrected_end_xy`) [m].
    """

    error_xyz_m: np.ndarray
    yaw_error_deg: float
    distance_m: float
    heading_corrected_error_xy_m: np.ndarray

    @property
    def xy_m(self) -> float:
        return float(np.hypot(self.error_xyz_m[0], self.error_xyz_m[1]))

    @property
    def xy_heading_corrected_m(self) -> float:
        return float(np.hypot(*self.heading_corrected_error_xy_m))

    @property
    def xy_pct(self) -> float | None:
        return 100.0 * self.xy_m / self.distance_m if self.distance_m > 0 else None

    @property
    def ddt_pct(self) -> dict[str, float | None]:
        """Paper eq. 5: |end error on each axis| / distance travelled x 100 [%]."""
        if self.distance_m <= 0:
            return dict.fromkeys(AXES)
        return {a: 100.0 * abs(float(e)) / self.distance_m for a, e in zip(AXES, self.error_xyz_m)}


# ----------------------------------------------------------------------------- helpers


def wrap_deg(angle_deg: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-180, 180) [deg]."""
    return (np.asarray(angle_deg, dtype=float) + 180.0) % 360.0 - 180.0


def moving_average(timestamps_s: np.ndarray, values: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving average over a time window: the mean of the samples within ±window_s/2.

    Works on irregular stamps; near the ends the window is truncated.

    Args:
        timestamps_s: (N,) sorted stamps [s].
        values: (N,) or (N, D) samples.
        window_s: full window width [s]; <= 0 returns the values unchanged.
    """
    x = np.asarray(values, dtype=float)
    if window_s <= 0 or len(x) < 2:
        return x.copy()
    t = np.asarray(timestamps_s, dtype=float)
    half = 0.5 * window_s + 1e-9  # inclusive of samples exactly half a window away
    lo = np.searchsorted(t, t - half, side="left")
    hi = np.searchsorted(t, t + half, side="right")
    x2 = x.reshape(len(x), -1)
    offset = x2.mean(axis=0)  # keeps the cumulative sum well conditioned
    csum = np.vstack([np.zeros((1, x2.shape[1])), np.cumsum(x2 - offset, axis=0)])
    out = (csum[hi] - csum[lo]) / (hi - lo)[:, None] + offset
    return out.reshape(x.shape)


def cumulative_distance(reference: Trajectory, smoothing_s: float = DEFAULT_SMOOTHING_S, planar: bool = True) -> np.ndarray:
    """Distance travelled from the first pose to each pose [m], on lightly smoothed positions.

    Args:
        reference: the trajectory (finite poses).
        smoothing_s: moving-average window over the positions [s] (mocap noise).
        planar: horizontal (xy) distance only.
    """
    if len(reference) < 2:
        return np.zeros(len(reference))
    p = moving_average(reference.timestamps_s, reference.positions_xyz, smoothing_s)
    if planar:
        p = p[:, :2]
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def path_length(reference: Trajectory, smoothing_s: float = DEFAULT_SMOOTHING_S, planar: bool = True) -> float:
    """Distance travelled [m]: horizontal length of the smoothed path (see ``cumulative_distance``)."""
    return float(cumulative_distance(_finite(reference), smoothing_s, planar)[-1]) if len(reference) > 1 else 0.0


def reference_velocity(reference: Trajectory, smoothing_s: float = DEFAULT_SMOOTHING_S) -> np.ndarray:
    """World velocity of the reference at its own stamps [m/s].

    Its own ``velocities_xyz`` if it has finite ones; otherwise central differences of the
    positions on their stamps (one-sided at the ends), smoothed over ``smoothing_s``.
    """
    if reference.velocities_xyz is not None and np.all(np.isfinite(reference.velocities_xyz)):
        return reference.velocities_xyz
    t, p = reference.timestamps_s, reference.positions_xyz
    if len(t) < 2:
        return np.zeros_like(p)
    v = np.empty_like(p)
    v[1:-1] = (p[2:] - p[:-2]) / (t[2:] - t[:-2])[:, None]
    v[0] = (p[1] - p[0]) / (t[1] - t[0])
    v[-1] = (p[-1] - p[-2]) / (t[-1] - t[-2])
    return moving_average(t, v, smoothing_s)


def _finite(reference: Trajectory) -> Trajectory:
    mask = finite_pose_mask(reference)
    return reference if mask.all() else subset(reference, np.nonzero(mask)[0])


def euler_rpy_deg(quat_xyzw: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw [deg] of world_R_base = Rz(yaw) Ry(pitch) Rx(roll)."""
    return Rotation.from_quat(quat_xyzw).as_euler("xyz", degrees=True)


# ----------------------------------------------------------------------------- metrics on associated pairs


def _ate(a: Association, al: Alignment) -> Result:
    est_p = a.estimate.positions_xyz @ al.rotation.T + al.translation
    err = np.linalg.norm(est_p - a.reference.positions_xyz, axis=1)
    return Result("ate", "m", err, a.estimate.timestamps_s, al, len(a), a.n_dropped_nonfinite)


def _path_pairs(positions_xyz: np.ndarray, delta_m: float) -> tuple[np.ndarray, np.ndarray]:
    """evo's ``filter_pairs_by_path`` (consecutive pairs): a new pair end each time the
    accumulated path since the previous end reaches ``delta_m``."""
    seg = np.linalg.norm(np.diff(positions_xyz, axis=0), axis=1)
    ids = [0]
    current = 0.0
    for k, d in enumerate(seg.tolist(), start=1):
        current += d
        if current >= delta_m:
            ids.append(k)
            current = 0.0
    ids_arr = np.asarray(ids, dtype=int)
    return ids_arr[:-1], ids_arr[1:]


def _rpe(a: Association, delta_m: float, pairs_from_reference: bool, name: str) -> Result:
    ref, est = a.reference, a.estimate
    i, j = _path_pairs((ref if pairs_from_reference else est).positions_xyz, delta_m)
    if len(i) == 0:
        raise EvalError(f"{name}: travels less than {delta_m} m, no RPE segment")
    # Translation of (ref_i^-1 ref_j)^-1 (est_i^-1 est_j) has the norm of the difference
    # of the two relative translations, each expressed in its own frame i.
    ref_rel = Rotation.from_quat(ref.orientations_quat_xyzw[i]).inv().apply(ref.positions_xyz[j] - ref.positions_xyz[i])
    est_rel = Rotation.from_quat(est.orientations_quat_xyzw[i]).inv().apply(est.positions_xyz[j] - est.positions_xyz[i])
    err = np.linalg.norm(est_rel - ref_rel, axis=1)
    return Result("rpe", "m", err, est.timestamps_s[j], None, len(a), a.n_dropped_nonfinite)


def _velocity(a: Association, al: Alignment, ref_velocity: np.ndarray, name: str) -> Result:
    if a.estimate.velocities_xyz is None:
        raise EvalError(f"{name}: has no velocity output")
    est_v = a.estimate.velocities_xyz @ al.rotation.T
    ref_v = ref_velocity[a.ref_idx]
    ok = np.all(np.isfinite(est_v), axis=1) & np.all(np.isfinite(ref_v), axis=1)
    if not ok.any():
        raise EvalError(f"{name}: no finite velocity to score")
    if not ok.all():
        log.warning("%s: velocity RMSE skips %d non-finite velocities", name, int(np.count_nonzero(~ok)))
    err = np.linalg.norm(est_v[ok] - ref_v[ok], axis=1)
    return Result("velocity", "m/s", err, a.estimate.timestamps_s[ok], al, len(a), a.n_dropped_nonfinite)


def _rpy(a: Association, al: Alignment) -> dict[str, Result]:
    est_q = (Rotation.from_matrix(al.rotation) * Rotation.from_quat(a.estimate.orientations_quat_xyzw)).as_quat()
    diff = np.abs(wrap_deg(euler_rpy_deg(est_q) - euler_rpy_deg(a.reference.orientations_quat_xyzw)))
    t = a.estimate.timestamps_s
    return {axis: Result(axis, "deg", diff[:, k], t, al, len(a), a.n_dropped_nonfinite) for k, axis in enumerate(RPY)}


def _nees(a: Association, al: Alignment) -> dict[str, float] | None:
    """Mean NEES of position and of orientation (3 dof each; 3 when the covariance is honest), after the
    first-pose alignment (translation and yaw: the directions no proprioceptive estimator observes start
    at zero error, as its covariance does). The covariance is (δp world [m], δθ body [rad]), the
    reference pose R = R_est Exp(δθ); the aligned position error is compared with R_al P_pp R_al^T.
    None without covariances; poses whose blocks are not positive definite are left out."""
    est, ref = a.estimate, a.reference
    if est.pose_covariances is None or len(est) == 0:
        return None
    P = np.asarray(est.pose_covariances, float)
    e_p = est.positions_xyz @ al.rotation.T + al.translation - ref.positions_xyz
    R_est = Rotation.from_matrix(al.rotation) * Rotation.from_quat(est.orientations_quat_xyzw)
    e_th = (R_est.inv() * Rotation.from_quat(ref.orientations_quat_xyzw)).as_rotvec()
    P_pp = np.einsum("ij,njk,lk->nil", al.rotation, P[:, :3, :3], al.rotation)
    out = {}
    for key, e, C in (("position", e_p, P_pp), ("orientation", e_th, P[:, 3:, 3:])):
        finite = np.all(np.isfinite(C), axis=(1, 2))
        w, V = np.linalg.eigh(np.where(finite[:, None, None], 0.5 * (C + np.swapaxes(C, 1, 2)), np.eye(3)))
        ok = finite & (w[:, 0] > 1e-12 * np.maximum(w[:, -1], 1e-300))
        if not np.any(ok):
            out[key] = None
            continue
        z = np.einsum("nji,nj->ni", V[ok], e[ok])  # the error in each covariance's eigenbasis
        out[key] = _num(float(np.mean(np.sum(z**2 / w[ok], axis=1))))
    return out


def _first_pose(a: Association) -> Alignment:
    ref, est = a.reference, a.estimate
    return first_pose_yaw_alignment(ref.positions_xyz[0], ref.orientations_quat_xyzw[0], est.positions_xyz[0], est.orientations_quat_xyzw[0])


def _end_drift(a: Association, cum_distance: np.ndarray) -> EndDrift:
    ref, est = a.reference, a.estimate
    al = _first_pose(a)
    err = al.rotation @ est.positions_xyz[-1] + al.translation - ref.positions_xyz[-1]
    yaw_est = np.rad2deg(yaw_rad(est.orientations_quat_xyzw[[0, -1]]))
    yaw_ref = np.rad2deg(yaw_rad(ref.orientations_quat_xyzw[[0, -1]]))
    dyaw = float(wrap_deg((yaw_est[1] - yaw_est[0]) - (yaw_ref[1] - yaw_ref[0])))
    distance = float(cum_distance[a.ref_idx[-1]] - cum_distance[a.ref_idx[0]])
    return EndDrift(err, dyaw, distance, heading_corrected_end_xy(a, al))


def heading_corrected_end_xy(a: Association, al: Alignment) -> np.ndarray:
    """End xy error [m] with the heading error taken out: the part the legs (speed, side slip) made.

    The estimate's horizontal path after ``al`` (the first-pose alignment), step by step,
    each step turned by minus the yaw error at its midpoint, (yaw_est − yaw_est_0) −
    (yaw_ref − yaw_ref_0), and summed from the reference's first position. With the true
    heading at every step this is the estimate's end error; the rest of ``end_xy`` is what
    its heading error (gyro bias and scale: unobservable without exteroception) did.
    """
    ref, est = a.reference, a.estimate
    p = (est.positions_xyz @ al.rotation.T)[:, :2]
    yaw_err = np.unwrap(yaw_rad(est.orientations_quat_xyzw)) - np.unwrap(yaw_rad(ref.orientations_quat_xyzw))
    yaw_err = yaw_err - yaw_err[0]
    mid = 0.5 * (yaw_err[1:] + yaw_err[:-1])
    step = np.diff(p, axis=0)
    c, s = np.cos(mid), np.sin(mid)
    turned = np.stack([c * step[:, 0] + s * step[:, 1], -s * step[:, 0] + c * step[:, 1]], axis=1)
    return ref.positions_xyz[0, :2] + turned.sum(axis=0) - ref.positions_xyz[-1, :2]


# ----------------------------------------------------------------------------- public metrics


def _pairs(reference: Trajectory, estimate: Trajectory, max_diff_s: float, name: str) -> tuple[Trajectory, Association]:
    reference = _finite(reference)
    return reference, associate(reference, estimate, max_diff_s, name=name)


def _se3(a: Association) -> Alignment:
    return umeyama_alignment(a.estimate.positions_xyz, a.reference.positions_xyz)


def ate(reference: Trajectory, estimate: Trajectory, max_diff_s: float = 0.01, name: str = "estimate") -> Result:
    """Absolute trajectory error (translation) after SE(3) Umeyama alignment, as ``evo_ape -a``.

    Args:
        reference: ground truth.
        estimate: the trajectory to score.
        max_diff_s: association tolerance [s].
        name: for error messages.

    Returns:
        Per-pair errors [m]; ``.rmse``, ``.max``; ``.alignment`` is ref_T_est.

    Raises:
        EvalError: no overlap, too few pairs, degenerate geometry, diverged estimate.
    """
    _, a = _pairs(reference, estimate, max_diff_s, name)
    return _ate(a, _se3(a))


def rpe(
    reference: Trajectory,
    estimate: Trajectory,
    delta_m: float = 1.0,
    max_diff_s: float = 0.01,
    pairs_from_reference: bool = False,
    name: str = "estimate",
) -> Result:
    """Relative pose error (translation) per ``delta_m`` of travel, as
    ``evo_rpe tum REF EST --delta 1 --delta_unit m`` (consecutive pairs).

    Args:
        reference: ground truth.
        estimate: the trajectory to score.
        delta_m: segment length [m], measured on the estimate's path (evo's default) or on
            the reference's with ``pairs_from_reference``.
        max_diff_s: association tolerance [s].
        name: for error messages.

    Returns:
        Per-segment errors [m]; in metrics.json ``rpe_trans_pct`` = ``rmse / delta_m * 100``.

    Raises:
        EvalError: as ``ate``, or no segment of ``delta_m``.
    """
    _, a = _pairs(reference, estimate, max_diff_s, name)
    return _rpe(a, delta_m, pairs_from_reference, name)


def velocity_errors(
    reference: Trajectory,
    estimate: Trajectory,
    max_diff_s: float = 0.01,
    smoothing_s: float = DEFAULT_SMOOTHING_S,
    name: str = "estimate",
) -> Result:
    """Paper eq. 4 for velocity: |R_align world_v_est − world_v_ref| per pair [m/s].

    Raises:
        EvalError: as ``ate``, or the estimate has no velocities.
    """
    reference, a = _pairs(reference, estimate, max_diff_s, name)
    return _velocity(a, _first_pose(a), reference_velocity(reference, smoothing_s), name)


def rpy_errors(reference: Trajectory, estimate: Trajectory, max_diff_s: float = 0.01, name: str = "estimate") -> dict[str, Result]:
    """Paper eq. 4 for orientation: |wrapped Euler-angle error| per axis [deg], after the first-pose yaw alignment.

    Returns:
        ``{"roll": Result, "pitch": Result, "yaw": Result}``.
    """
    _, a = _pairs(reference, estimate, max_diff_s, name)
    return _rpy(a, _first_pose(a))


def end_drift(
    reference: Trajectory,
    estimate: Trajectory,
    max_diff_s: float = 0.01,
    smoothing_s: float = DEFAULT_SMOOTHING_S,
    name: str = "estimate",
) -> EndDrift:
    """Error at the last associated pose after translation + yaw alignment of the first.

    Also gives the paper's DDT (eq. 5) per axis: ``end_drift(...).ddt_pct``.
    """
    reference, a = _pairs(reference, estimate, max_diff_s, name)
    return _end_drift(a, cumulative_distance(reference, smoothing_s))


def ddt(
    reference: Trajectory,
    estimate: Trajectory,
    max_diff_s: float = 0.01,
    smoothing_s: float = DEFAULT_SMOOTHING_S,
    name: str = "estimate",
) -> dict[str, float | None]:
    """Paper eq. 5: drift per distance travelled per axis [%] (``{"x", "y", "z"}``)."""
    return end_drift(reference, estimate, max_diff_s, smoothing_s, name).ddt_pct


def aligned_pairs(
    reference: Trajectory, estimate: Trajectory, method: str = "se3", max_diff_s: float = 0.01, name: str = "estimate"
) -> tuple[Association, Alignment]:
    """The pose pairs the metrics score and the alignment they score them after.

    Args:
        method: ``"se3"`` (the ATE alignment) or ``"first_pose"`` (translation + yaw of
            the first pair: orientation, velocity, end drift and DDT).

    Raises:
        EvalError: as ``ate``.
    """
    _, a = _pairs(reference, estimate, max_diff_s, name)
    if method == "se3":
        return a, _se3(a)
    if method == "first_pose":
        return a, _first_pose(a)
    raise ValueError(f"unknown alignment method '{method}' (se3, first_pose)")


def align_trajectory(
    reference: Trajectory, estimate: Trajectory, method: str = "se3", max_diff_s: float = 0.01, name: str = "estimate"
) -> Trajectory:
    """The whole estimate moved into the reference frame, for plotting.

    Args:
        method: ``"se3"`` (the ATE alignment) or ``"first_pose"`` (translation + yaw of the first pair).
    """
    _, al = aligned_pairs(reference, estimate, method, max_diff_s, name)
    return al.apply(_finite(estimate))


# ----------------------------------------------------------------------------- metrics.json


TIMING_KEYS = ("output_rate_hz", "update_ms_p50", "update_ms_p99", "realtime_factor")


def _num(x: float | None) -> float | None:
    """A JSON-safe number: None for missing, NaN or Inf."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _optional(fn: Any, what: str, name: str) -> Any:
    try:
        return fn()
    except EvalError as exc:
        log.warning("%s: no %s (%s)", name, what, _reason(exc, name))
        return None


def _score(
    reference: Trajectory,
    estimate: Trajectory,
    cum_distance: np.ndarray,
    ref_velocity: np.ndarray,
    timing: dict[str, float] | None,
    config: EvalConfig,
    name: str,
) -> dict[str, Any]:
    a = associate(reference, estimate, config.max_time_diff_s, name=name)
    al = _se3(a)
    ate_res = _ate(a, al)
    rpe_res = _optional(lambda: _rpe(a, config.rpe_delta_m, False, name), "RPE", name)
    al4 = _first_pose(a)
    vel_res = _optional(lambda: _velocity(a, al4, ref_velocity, name), "velocity RMSE", name)
    rpy = _rpy(a, al4)
    nees = _nees(a, al4)
    drift = _end_drift(a, cum_distance)
    timing = timing or {}
    return {
        "ate_rmse_m": _num(ate_res.rmse),
        "ate_max_m": _num(ate_res.max),
        "rpe_trans_pct": _num(rpe_res.rmse / config.rpe_delta_m * 100.0) if rpe_res is not None else None,
        "ddt_pct": {k: _num(v) for k, v in drift.ddt_pct.items()},
        "rmse_rpy_deg": {k: _num(r.rmse) for k, r in rpy.items()},
        "rmse_velocity_mps": _num(vel_res.rmse) if vel_res is not None else None,
        "end_xy_m": _num(drift.xy_m),
        "end_yaw_deg": _num(abs(drift.yaw_error_deg)),
        "end_xy_pct": _num(drift.xy_pct),
        "end_xy_heading_corrected_m": _num(drift.xy_heading_corrected_m),
        "nees": nees,  # {"position", "orientation"}: mean, 3 when honest; None without covariances
        **{k: _num(timing.get(k)) for k in TIMING_KEYS},
    }


def evaluate(
    reference: Trajectory,
    estimates: dict[str, Trajectory],
    timings: dict[str, dict[str, float]] | None = None,
    config: EvalConfig | None = None,
    log_name: str = "",
) -> dict[str, Any]:
    """Score every estimate against the reference: the ``metrics.json`` of DESIGN.md.

    Args:
        reference: ground truth.
        estimates: name -> estimated trajectory.
        timings: name -> ``RunResult.timing()`` (output rate, update p50/p99, real-time
            factor); missing names get ``None``.
        config: association tolerance, RPE segment, smoothing window.
        log_name: the log's name for the ``"log"`` field.

    Returns:
        ``{"log", "duration_s", "path_length_m", "estimators": {name: {...}}, "failed":
        {name: reason}}``: per scored estimator the keys of DESIGN.md plus ``end_xy_pct``
        and ``end_xy_heading_corrected_m``, plain floats, ``None`` where a metric does not
        apply; per estimate that could not be scored the reason (see the module docstring).

    Raises:
        EvalError: no estimate can be scored (each one's reason in the message), or a
            reference with fewer than two poses.
    """
    config = config or EvalConfig()
    reference = _finite(reference)
    if len(reference) < 2:
        raise EvalError("the reference trajectory has fewer than two poses")
    cum = cumulative_distance(reference, config.path_smoothing_s)
    ref_velocity = reference_velocity(reference, config.path_smoothing_s)
    timings = timings or {}
    scores: dict[str, Any] = {}
    failed: dict[str, str] = {}
    for name, est in estimates.items():
        try:
            if len(est) == 0:
                raise EvalError("produced no output")
            scores[name] = _score(reference, est, cum, ref_velocity, timings.get(name), config, name)
        except EvalError as exc:
            failed[name] = _reason(exc, name)
            log.warning("%s: not scored (%s)", name, failed[name])
    if not scores:
        reasons = "; ".join(f"{n}: {r}" for n, r in failed.items()) or "no estimates given"
        raise EvalError(f"no estimator could be scored ({reasons})")
    return {
        "log": log_name,
        "duration_s": _num(reference.duration_s),
        "path_length_m": _num(cum[-1]),
        "estimators": scores,
        "failed": failed,
    }


def _reason(exc: EvalError, name: str) -> str:
    """The error's message without a leading ``"<name>: "`` (the name is the key)."""
    text = str(exc)
    return text[len(name) + 2 :] if text.startswith(f"{name}: ") else text


def write_metrics(out_dir: str | Path, metrics: dict[str, Any], filename: str = "metrics.json") -> Path:
    """Write ``metrics`` as JSON (``None`` becomes ``null``) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    target = out / filename
    target.write_text(json.dumps(metrics, indent=2) + "\n")
    return target
