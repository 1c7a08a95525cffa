"""Leg odometry: base velocity from the stance legs (Jacobian or the paper's eq. 3) and
base position by the paper's Algorithms 1 and 2.

A stance foot is taken to be still on the ground. With the base angular velocity ω (base
frame) and the foot point c in the base frame, c's world velocity is
world_R_base (base_v + ω × c + ċ) = 0, so each stance foot gives

    Jacobian (standard):   base_v = −(J_c q̇_leg + ω × c)
    window (paper eq. 3):  base_v = −((a_k − a_{k−n}) / (t_k − t_{k−n}) + ω × a)

with ω × a either ω_k × a_k (the paper) or its trapezoidal mean over the window (exact for
a foot fixed in the world: the window difference is the integral of −(v + ω × a)).
q̇ is the logged joint velocity when there is one, else a causal least-squares
derivative (``differentiator.py``); the velocity is then evaluated at the differentiator's
lag, with the Jacobian, foot point and gyro rate of that sample (``LegVelocity.delay_s``).

Rolling spherical feet. The foot link ends in a sphere of radius r (the URDF collision
sphere) centred on the foot frame. Rolling without slip, the foot's material point at the
sphere's lowest point c = p − r·u (u = world up in the base frame, u = world_R_baseᵀ e_z,
or e_z without an orientation) has zero velocity, not the foot-frame origin p. So

    J_c = J_p + r [u]× J_ω           (the Jacobian of that material point; J_ω: angular rows)
    base_v = −(J_c q̇ + ω × c)         = −(J_p q̇ + ω × p) + ω_foot × (r u)

and the geometric contact point itself moves along the ground as the sphere rolls. The
world-fixed point is the touchdown contact; in the base frame it sits at the anchor

    a = p − r u − s,   ṡ = ω_foot × (r u) − ω × s,   s = 0 at touchdown

(s: the centre's rolling travel since touchdown, kept in base axes). Positions
(Algorithms 1 and 2) and the window velocity use the anchors; :attr:`LegOdometry.base_p_feet`
holds them (the foot origins p when rolling is off).

Covariance per foot, with white encoder noise σ_q, the differentiator's weights c_i, gyro
noise σ_ω and a floor σ_f for model error and compliance:

    Σ_v = σ_q² Σc_i² J_c J_cᵀ + σ_ω² [c]× [c]×ᵀ + σ_f² I           (Jacobian)
    Σ_v = σ_q² (J_k J_kᵀ + J_{k−n} J_{k−n}ᵀ) / Δt² + σ_ω²' [a]× [a]×ᵀ + σ_f² I   (window)

The feet are fused by information weighting over the encoder and floor terms; the gyro
noise, common to all feet, is added once to the fused covariance (G Σ_ω Gᵀ with
G = Σ_i W_i [c_i]×, W_i the fusion weights), not as if it were independent per foot.

Which samples a foot counts for. It must be in stance over the whole window the method
reads (the differentiator's N samples, or eq. 3's n + 1), plus ``skip_touchdown_samples``
after a touchdown. With ``liftoff_guard_samples`` G a foot counts at sample k − G only if
it is still in stance at k: velocities and :attr:`LegOdometry.last_sample` then refer to
k − G. On the real Go1 the foot sensor lags the lift-off: in the last 15-25 ms before the
reading falls below its threshold the foot already swings at ~1 m/s, and counting it
makes the lap ~7 % short (``benchmarks/leg_odometry_distance.py``).

Bad input: a joint sample with a stamp that does not increase or non-finite values is
dropped; a gap in the joint stamps longer than ``max_joint_gap_s`` restarts the history;
encoders frozen (all positions unchanged for ``frozen_s`` while the gyro shows more than
``frozen_gyro_radps``) give no output until they move again, then the history restarts.
All of it is counted in :meth:`LegOdometry.summary`.
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from fgquad.frontend.differentiator import LeastSquaresDifferentiator
from fgquad.geometry import skew
from fgquad.measurements import JointState

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)

METHODS = ("jacobian", "window")
_E_Z = np.array([0.0, 0.0, 1.0])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis of (..., 3) arrays (numpy's cross is ~20x slower on small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _skew_stack(v: np.ndarray) -> np.ndarray:
    """[v_i]× for each row of (m, 3) ``v``, shape (m, 3, 3)."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


@dataclass(slots=True)
class LegVelocity:
    """Base velocity from the stance legs.

    Attributes:
        stamp_s: stamp of the joint sample that produced it [s].
        base_v: base linear velocity in the base frame [m/s], fused over ``feet``.
        covariance: (3, 3) of ``base_v``.
        feet: the stance feet used.
        per_foot_v: each stance foot's own estimate of ``base_v`` (base frame) [m/s].
        per_foot_cov: (3, 3) covariance of each, gyro noise included.
        method: ``"jacobian"`` or ``"window"``.
        delay_s: the velocity is that of ``stamp_s − delay_s`` (the differentiator's lag,
            half the window for eq. 3) [s].
    """

    stamp_s: float
    base_v: np.ndarray
    covariance: np.ndarray
    feet: tuple[str, ...]
    per_foot_v: dict[str, np.ndarray]
    per_foot_cov: dict[str, np.ndarray]
    method: str
    delay_s: float = 0.0


@dataclass(slots=True)
class KinematicSample:
    """One accepted joint sample, as the position algorithms consume it.

    Attributes:
        stamp_s: joint stamp [s].
        base_p_feet: (F, 3) world-fixed foot points in the base frame (anchors) [m].
        stance: (F,) feet in stance for more than ``skip_touchdown_samples`` samples.
        contiguous: follows the previous accepted sample without a restart.
        world_R_base: the orientation given with the sample, or None.
    """

    stamp_s: float
    base_p_feet: np.ndarray
    stance: np.ndarray
    contiguous: bool
    world_R_base: np.ndarray | None = None


@dataclass(slots=True)
class _Sample:
    stamp_s: float
    q: np.ndarray  # (nq,) pinocchio order
    omega: np.ndarray  # (3,) base angular velocity, base frame
    contact: np.ndarray  # (F, 3) foot material point c (p − r u, or p)
    jac: np.ndarray  # (F, 3, n_leg) its Jacobian over the leg joints
    jac_rot: np.ndarray  # (F, 3, n_leg) angular rows of the foot-link Jacobian
    up: np.ndarray  # (3,) world up in the base frame
    anchors: np.ndarray  # (F, 3) world-fixed points a = c − s
    stance: np.ndarray  # (F,) bool
    qd: np.ndarray | None  # logged joint velocities, pinocchio order
    world_R_base: np.ndarray | None = None


class LegOdometry:
    """Per-joint-sample base velocity from the stance legs, with covariance.

    Args:
        robot: leg kinematics (pinocchio model, feet by name).
        method: ``"jacobian"`` (−(J q̇ + ω × c)) or ``"window"`` (the paper's eq. 3).
        encoder_sigma_rad: encoder white noise [rad].
        joint_velocity_sigma_radps: noise of logged joint velocities [rad/s].
        gyro_sigma_radps: noise of the ``base_omega`` passed in, per axis [rad/s].
        velocity_floor_mps: per-axis standard deviation added per foot (model error,
            compliance) [m/s].
        differentiator: q̇ from the joint positions when the log has no velocities.
        window_samples: n of eq. 3.
        window_omega: ``"mean"`` (trapezoidal mean of ω × a over the window) or
            ``"latest"`` (ω_k × a_k, the paper).
        skip_touchdown_samples: stance samples ignored after a touchdown, on top of those
            the method needs (the differentiator's window, or n + 1).
        liftoff_guard_samples: G; a foot counts at sample k − G only if it is still in stance
            at k, so velocities and :attr:`last_sample` refer to k − G (a foot sensor that
            lags the lift-off then does not let a lifting foot in; it delays them by G samples).
        rolling_feet: model the rolling foot sphere (off: the foot-frame origin is the contact).
        foot_radius_m: sphere radius, one for all feet or one per foot; None: the URDF's.
        max_joint_gap_s: a longer gap between joint stamps restarts the history [s].
        frozen_s: positions unchanged this long while the gyro moves = frozen encoders [s].
        frozen_gyro_radps: gyro rate that counts as motion for ``frozen_s``.
        still_window_s, still_tolerance_rad: :meth:`joints_still` is True when no joint
            moved more than the tolerance over the window.
    """

    def __init__(
        self,
        robot: RobotModel,
        method: str = "jacobian",
        encoder_sigma_rad: float = 1.0e-3,
        joint_velocity_sigma_radps: float = 0.05,
        gyro_sigma_radps: float = 0.02,
        velocity_floor_mps: float = 0.01,
        differentiator: LeastSquaresDifferentiator | None = None,
        window_samples: int = 15,
        window_omega: str = "mean",
        skip_touchdown_samples: int = 0,
        liftoff_guard_samples: int = 0,
        rolling_feet: bool = False,
        foot_radius_m: float | Sequence[float] | None = None,
        max_joint_gap_s: float = 0.05,
        frozen_s: float = 0.03,
        frozen_gyro_radps: float = 0.1,
        still_window_s: float = 0.1,
        still_tolerance_rad: float = 5.0e-3,
    ) -> None:
        if method not in METHODS:
            raise ValueError(f"leg odometry method must be one of {METHODS}")
        if window_omega not in ("mean", "latest"):
            raise ValueError("window_omega must be 'mean' or 'latest'")
        if window_samples < 1:
            raise ValueError("window_samples must be at least 1")
        import pinocchio as pin

        self._pin = pin
        self.robot = robot
        self.method = method
        self.foot_names: tuple[str, ...] = tuple(robot.foot_names)
        self._cols = [np.asarray(f.v_indices, int) for f in robot.feet]
        if len({len(c) for c in self._cols}) != 1:
            raise ValueError("every leg must have the same number of joints")  # keeps the (F, 3, n) arrays
        self._leg_cols = np.array(self._cols)  # (F, n_leg)
        self._foot_rows = np.arange(len(self._cols))[:, None]
        self._frame_ids = [f.frame_id for f in robot.feet]
        self.sigma_q = float(encoder_sigma_rad)
        self.sigma_qd = float(joint_velocity_sigma_radps)
        self.sigma_w = float(gyro_sigma_radps)
        self.floor_var = float(velocity_floor_mps) ** 2
        self._floor = self.floor_var * np.eye(3)
        self.diff = differentiator or LeastSquaresDifferentiator()
        self.window_samples = int(window_samples)
        self.window_omega = window_omega
        self.skip_touchdown = int(skip_touchdown_samples)
        self.guard = int(liftoff_guard_samples)
        if self.skip_touchdown < 0 or self.guard < 0:
            raise ValueError("skip_touchdown_samples and liftoff_guard_samples must not be negative")
        self.rolling = bool(rolling_feet)
        radii = [f.radius_m for f in robot.feet] if foot_radius_m is None else foot_radius_m
        self.radius = np.broadcast_to(np.asarray(radii, float), (len(self.foot_names),)).copy()
        if not self.rolling:
            self.radius[:] = 0.0
        self._radius_col = self.radius[:, None]
        self.max_gap_s = float(max_joint_gap_s)
        self.frozen_s = float(frozen_s)
        self.frozen_gyro = float(frozen_gyro_radps)
        self.still_window_s = float(still_window_s)
        self.still_tol = float(still_tolerance_rad)
        self._history: deque[_Sample] = deque(maxlen=max(self.diff.window, self.window_samples + 1) + self.guard)
        self._still: deque[tuple[float, np.ndarray]] = deque()
        n_feet = len(self.foot_names)
        self._run = np.zeros(n_feet, int)  # consecutive contiguous stance samples, per foot
        self._rolled = np.zeros((n_feet, 3))  # s: rolling travel since touchdown, base axes
        self._last_stamp: float | None = None
        self._last_positions: np.ndarray | None = None
        self._unchanged_since: float | None = None
        self._unchanged_gyro = 0.0
        self._frozen = False
        self._restart = True
        self.base_p_feet = np.full((n_feet, 3), np.nan)
        self.last_sample: KinematicSample | None = None
        self._counters: Counter[str] = Counter()

    # ------------------------------------------------------------------ interface

    def update(
        self,
        joints: JointState,
        base_omega: np.ndarray,
        stance: dict[str, bool],
        world_R_base: np.ndarray | None = None,
    ) -> LegVelocity | None:
        """Consume one joint sample; return the base velocity or None.

        Args:
            joints: encoder reading (positions by name; velocities used when present).
            base_omega: base angular velocity in the base frame [rad/s] (bias-corrected gyro
                rotated by base_R_imu).
            stance: foot name -> in stance; feet not named are in swing.
            world_R_base: current base orientation, for world up in the base frame (rolling
                feet); None: up is taken as the base z axis.

        Returns:
            None when no foot qualifies, the history is too short, or the sample was
            rejected (see :meth:`summary`).
        """
        self.last_sample = None
        sample = self._accept(joints, base_omega, stance, world_R_base)
        if sample is None:
            return None
        self._counters["samples"] += 1
        if self.method == "jacobian":
            out = self._jacobian_velocity()
        else:
            out = self._window_velocity()
        if out is not None:
            self._counters["outputs"] += 1
            self._counters["foot_velocities"] += len(out.feet)
        return out

    def joints_still(self) -> bool:
        """True if no joint moved more than ``still_tolerance_rad`` over the last ``still_window_s``."""
        if len(self._still) < 2 or self._still[-1][0] - self._still[0][0] < self.still_window_s - 1e-9:
            return False
        q = np.array([s[1] for s in self._still])
        return bool(np.max(q.max(axis=0) - q.min(axis=0)) <= self.still_tol)

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"method": self.method, "rolling_feet": self.rolling}
        out.update(self._counters)
        return out

    # ------------------------------------------------------------------ 1. accept, kinematics, anchors

    def _accept(
        self, joints: JointState, base_omega: np.ndarray, stance: dict[str, bool], world_R_base: np.ndarray | None
    ) -> _Sample | None:
        t = float(joints.stamp_s)
        positions = np.asarray(joints.positions, float)
        omega = np.asarray(base_omega, float)
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(omega)) and np.isfinite(t)):
            self._counters["rejected_nonfinite"] += 1
            return None
        if self._last_stamp is not None and t <= self._last_stamp:
            self._counters["rejected_stamp"] += 1
            return None
        if self._is_frozen(t, positions, omega):
            self._counters["frozen_samples"] += 1
            self._last_stamp = t
            return None
        if self._last_stamp is not None and t - self._last_stamp > self.max_gap_s:
            self._counters["joint_gaps"] += 1
            self._restart = True
        self._last_stamp = t
        q = self.robot.q_from_named(joints.names, positions)
        qd = None
        if joints.velocities is not None and np.all(np.isfinite(joints.velocities)):
            qd = self.robot.q_from_named(joints.names, np.asarray(joints.velocities, float))
        up = _E_Z if world_R_base is None else np.asarray(world_R_base, float)[2]  # = world_R_baseᵀ e_z
        stance_mask = np.array([bool(stance.get(f, False)) for f in self.foot_names])
        sample = self._kinematics(t, q, omega, up, stance_mask, qd)
        sample.world_R_base = None if world_R_base is None else np.asarray(world_R_base, float)
        if self._restart:
            self._history.clear()
            self._run[:] = 0
            self._counters["history_restarts"] += 1
            self._restart = False
        self._roll(sample)
        self._run = np.where(stance_mask, self._run + 1, 0)
        self._history.append(sample)
        self._still.append((t, q))
        while self._still and t - self._still[0][0] > self.still_window_s + 1e-9:
            self._still.popleft()
        self.base_p_feet = sample.anchors
        G = self.guard
        if len(self._history) > G:
            at = self._history[-1 - G]
            stance_now = self._run > G + self.skip_touchdown
            self.last_sample = KinematicSample(at.stamp_s, at.anchors, stance_now, len(self._history) > G + 1, at.world_R_base)
        return sample

    def _is_frozen(self, t: float, positions: np.ndarray, omega: np.ndarray) -> bool:
        """Frozen encoders: positions unchanged for ``frozen_s`` while the gyro shows motion."""
        unchanged = self._last_positions is not None and np.array_equal(positions, self._last_positions)
        self._last_positions = positions.copy()
        if not unchanged:
            if self._frozen:  # moving again: what came before is stale
                self._frozen = False
                self._restart = True
            self._unchanged_since = None
            self._unchanged_gyro = 0.0
            return False
        if self._unchanged_since is None:
            self._unchanged_since = self._last_stamp if self._last_stamp is not None else t
        self._unchanged_gyro = max(self._unchanged_gyro, float(np.max(np.abs(omega))))
        if not self._frozen and t - self._unchanged_since >= self.frozen_s - 1e-9 and self._unchanged_gyro >= self.frozen_gyro:
            self._frozen = True
            self._counters["frozen_episodes"] += 1
            log.debug("encoders frozen since %.3f s", self._unchanged_since)
        return self._frozen

    def _kinematics(
        self, t: float, q: np.ndarray, omega: np.ndarray, up: np.ndarray, stance: np.ndarray, qd: np.ndarray | None
    ) -> _Sample:
        pin, model, data = self._pin, self.robot.model, self.robot.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        J = np.array([pin.getFrameJacobian(model, data, fid, frame) for fid in self._frame_ids])  # (F, 6, nv)
        J = J[self._foot_rows, :, self._leg_cols].transpose(0, 2, 1)  # (F, 6, n_leg): the leg's own columns
        p = np.array([data.oMf[fid].translation for fid in self._frame_ids])
        jac_rot = J[:, 3:]
        if self.rolling:
            contact = p - self.radius[:, None] * up
            jac = J[:, :3] + self.radius[:, None, None] * (skew(up) @ jac_rot)
        else:
            contact, jac = p, J[:, :3]
        return _Sample(t, q, omega, contact, jac, jac_rot, up, contact, stance, qd)

    def _roll(self, sample: _Sample) -> None:
        """Integrate each stance foot's rolling travel s; anchors a = c − s."""
        prev = self._history[-1] if self._history else None
        if not self.rolling or prev is None:
            self._rolled[:] = 0.0
            return
        rolling = sample.stance & prev.stance
        if not rolling.any():
            self._rolled[:] = 0.0
            return
        dt = sample.stamp_s - prev.stamp_s
        dtheta = 0.5 * (prev.omega + sample.omega) * dt  # base rotation, base axes
        dq = sample.q[self._leg_cols] - prev.q[self._leg_cols]  # (F, n_leg)
        dphi = dtheta + np.einsum("fij,fj->fi", prev.jac_rot + sample.jac_rot, dq) * 0.5  # foot rotations
        s = self._rolled
        rolled = s - cross(dtheta, s) + self._radius_col * cross(dphi, 0.5 * (prev.up + sample.up))
        self._rolled = np.where(rolling[:, None], rolled, 0.0)
        sample.anchors = sample.contact - self._rolled

    # ------------------------------------------------------------------ 2. velocity per stance foot

    def _jacobian_velocity(self) -> LegVelocity | None:
        hist, G = self._history, self.guard
        latest = hist[-1]
        if latest.qd is not None:
            if len(hist) < 1 + G:
                self._counters["warming_up"] += 1
                return None
            at = hist[-1 - G]
            qd, qd_var, need = at.qd, self.sigma_qd**2, 1
        else:
            n = self.diff.window
            if len(hist) < n + G:
                self._counters["warming_up"] += 1
                return None
            window = [hist[j] for j in range(len(hist) - G - n, len(hist) - G)]
            c = self.diff.weights(np.array([s.stamp_s for s in window]))
            qd = c @ np.array([s.q for s in window])
            qd_var = self.sigma_q**2 * float(c @ c)
            at, need = window[-1 - self.diff.lag_samples], n
        feet = np.flatnonzero(self._run >= need + G + self.skip_touchdown)
        if len(feet) == 0:
            self._counters["no_stance"] += 1
            return None
        J = at.jac[feet]  # (m, 3, n_leg)
        levers = at.contact[feet]
        per_v = -(np.einsum("fij,fj->fi", J, qd[self._leg_cols[feet]]) + cross(at.omega, levers))
        per_enc = qd_var * (J @ J.transpose(0, 2, 1))
        return self._fuse(latest.stamp_s, feet, per_v, per_enc, levers, self.sigma_w**2, latest.stamp_s - at.stamp_s, "jacobian")

    def _window_velocity(self) -> LegVelocity | None:
        hist, G = self._history, self.guard
        n = self.window_samples
        if len(hist) < n + 1 + G:
            self._counters["warming_up"] += 1
            return None
        feet = np.flatnonzero(self._run >= n + 1 + G + self.skip_touchdown)
        if len(feet) == 0:
            self._counters["no_stance"] += 1
            return None
        window = [hist[j] for j in range(len(hist) - G - n - 1, len(hist) - G)]
        first, last = window[0], window[-1]
        dt = last.stamp_s - first.stamp_s
        if self.window_omega == "mean":  # trapezoidal weights over the window's stamps
            h = np.diff([s.stamp_s for s in window])
            trap = (np.r_[h, 0.0] + np.r_[0.0, h]) / (2.0 * dt)
            anchors = np.array([s.anchors[feet] for s in window])  # (n + 1, m, 3)
            omegas = np.array([s.omega for s in window])[:, None, :]
            rot = np.einsum("k,kfi->fi", trap, cross(omegas, anchors))
            levers = np.einsum("k,kfi->fi", trap, anchors)
            gyro_var = self.sigma_w**2 * float(trap @ trap)
        else:
            levers = last.anchors[feet]
            rot = cross(last.omega, levers)
            gyro_var = self.sigma_w**2
        per_v = -((last.anchors[feet] - first.anchors[feet]) / dt + rot)
        J1, J0 = last.jac[feet], first.jac[feet]
        per_enc = self.sigma_q**2 * (J1 @ J1.transpose(0, 2, 1) + J0 @ J0.transpose(0, 2, 1)) / dt**2
        delay = hist[-1].stamp_s - 0.5 * (first.stamp_s + last.stamp_s)
        return self._fuse(hist[-1].stamp_s, feet, per_v, per_enc, levers, gyro_var, delay, "window")

    # ------------------------------------------------------------------ 3. fusion

    def _fuse(
        self,
        stamp_s: float,
        feet: np.ndarray,
        per_v: np.ndarray,
        per_enc: np.ndarray,
        levers: np.ndarray,
        gyro_var: float,
        delay_s: float,
        method: str,
    ) -> LegVelocity:
        """Information-weighted mean over the feet; the common gyro noise (lever c × δω) added once.

        Args:
            per_v: (m, 3) per-foot base velocities; per_enc: (m, 3, 3) their encoder covariances;
            levers: (m, 3) the points the gyro error δω is crossed with.
        """
        per_model = per_enc + self._floor
        infos = np.linalg.inv(per_model)
        cov = np.linalg.inv(infos.sum(axis=0))
        weights = cov @ infos  # (m, 3, 3)
        v = np.einsum("fij,fj->i", weights, per_v)
        skews = _skew_stack(levers)
        G = (weights @ skews).sum(axis=0)
        cov = cov + gyro_var * (G @ G.T)
        per_cov = per_model + gyro_var * (skews @ skews.transpose(0, 2, 1))
        names = tuple(self.foot_names[i] for i in feet)
        per_v_d = dict(zip(names, per_v))
        per_cov_d = dict(zip(names, per_cov))
        return LegVelocity(
            stamp_s=stamp_s,
            base_v=np.asarray(v, float),
            covariance=0.5 * (cov + cov.T),
            feet=names,
            per_foot_v=per_v_d,
            per_foot_cov=per_cov_d,
            method=method,
            delay_s=float(delay_s),
        )


# ----------------------------------------------------------------------------- base position: Algorithms 1 and 2


class _Coasting:
    """Moves a position on a given velocity over steps no foot supports, for a bounded time."""

    def __init__(self, max_coast_s: float) -> None:
        self.max_coast_s = float(max_coast_s)
        self._coasted_s = 0.0
        self._stamp: float | None = None
        self.unsupported = 0  # samples no foot supported
        self.coasted = 0  # of those, samples moved on the velocity

    def step_s(self, stamp_s: float) -> float:
        dt = 0.0 if self._stamp is None else stamp_s - self._stamp
        self._stamp = stamp_s
        return dt

    def supported(self) -> None:
        self._coasted_s = 0.0

    def coast(self, dt: float, world_v_base: np.ndarray | None) -> np.ndarray:
        """Displacement for an unsupported step of ``dt``: on the velocity up to the limit, then none."""
        self.unsupported += 1
        used = min(dt, self.max_coast_s - self._coasted_s)
        if world_v_base is None or used <= 0.0:
            return np.zeros(3)
        self._coasted_s += used
        self.coasted += 1
        return np.asarray(world_v_base, float) * used


class IncrementalLegPosition:
    """Paper Algorithm 1: base displacement from the per-sample change of the stance feet.

    Over the feet in stance at both k−1 and k (and a contiguous history):

        Δworld_p_base = −mean_i(world_R_base(k) a_i(k) − world_R_base(k−1) a_i(k−1))

    with a_i the world-fixed foot points in the base frame (``LegOdometry.base_p_feet``).
    A step no foot supports (a flight phase, a restart) moves the base on the velocity
    given to :meth:`update`, for at most ``max_coast_s`` in a row, else holds it.

    Args:
        world_p_base0: start position [m].
        max_coast_s: longest run of unsupported steps moved on the velocity [s].
    """

    def __init__(self, world_p_base0: np.ndarray, max_coast_s: float = 0.2) -> None:
        self.world_p_base = np.asarray(world_p_base0, float).copy()
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # (world-rotated feet, stance)
        self.coasting = _Coasting(max_coast_s)

    def update(self, world_R_base: np.ndarray, sample: KinematicSample, world_v_base: np.ndarray | None = None) -> bool:
        """Advance by one joint sample; False when no foot supports the step.

        Args:
            world_R_base: base orientation at the sample.
            sample: ``LegOdometry.last_sample``.
            world_v_base: velocity to coast on if no foot supports the step [m/s].
        """
        dt = self.coasting.step_s(sample.stamp_s)
        rotated = sample.base_p_feet @ np.asarray(world_R_base, float).T
        prev, self._prev = self._prev, (rotated, sample.stance)
        both = sample.stance & prev[1] if (prev is not None and sample.contiguous) else np.zeros(len(rotated), bool)
        if not both.any():
            if prev is not None:
                self.world_p_base = self.world_p_base + self.coasting.coast(dt, world_v_base)
            return False
        self.coasting.supported()
        self.world_p_base = self.world_p_base - np.mean(rotated[both] - prev[0][both], axis=0)
        return True


class FootholdLegPosition:
    """Paper Algorithm 2: base position relative to each leg's footholds.

    At a touchdown the foothold world_p_foot_i = world_p_base + world_R_base a_i is
    registered from the current estimate; while feet stand,

        world_p_base = mean_i(world_p_foot_i − world_R_base a_i)

    over the stance feet that already have a foothold; new footholds are registered after
    the position is computed, and a lifted foot forgets its foothold. Unsupported steps
    coast as in :class:`IncrementalLegPosition`.

    Args:
        world_p_base0: start position [m].
        n_feet: number of feet.
        max_coast_s: longest run of unsupported steps moved on the velocity [s].
    """

    def __init__(self, world_p_base0: np.ndarray, n_feet: int, max_coast_s: float = 0.2) -> None:
        self.world_p_base = np.asarray(world_p_base0, float).copy()
        self.footholds = np.full((n_feet, 3), np.nan)
        self.coasting = _Coasting(max_coast_s)

    def update(self, world_R_base: np.ndarray, sample: KinematicSample, world_v_base: np.ndarray | None = None) -> bool:
        """Advance by one joint sample; False when no stance foot has a foothold yet."""
        dt = self.coasting.step_s(sample.stamp_s)
        R = np.asarray(world_R_base, float)
        if not sample.contiguous:
            self.footholds[:] = np.nan
        rotated = sample.base_p_feet @ R.T
        self.footholds[~sample.stance] = np.nan
        known = sample.stance & np.all(np.isfinite(self.footholds), axis=1)
        supported = bool(known.any())
        if supported:
            self.coasting.supported()
            self.world_p_base = np.mean(self.footholds[known] - rotated[known], axis=0)
        elif dt > 0.0:
            self.world_p_base = self.world_p_base + self.coasting.coast(dt, world_v_base)
        new = sample.stance & ~known
        self.footholds[new] = self.world_p_base + rotated[new]
        return supported


# ----------------------------------------------------------------------------- factory


def make_leg_odometry(config: FgquadConfig, robot: RobotModel) -> LegOdometry:
    """Build :class:`LegOdometry` from ``config.leg_odometry``."""
    c = config.leg_odometry
    return LegOdometry(
        robot,
        method=c.method,
        encoder_sigma_rad=c.encoder_sigma_rad,
        joint_velocity_sigma_radps=c.joint_velocity_sigma_radps,
        gyro_sigma_radps=c.gyro_sigma_radps,
        velocity_floor_mps=c.velocity_floor_mps,
        differentiator=LeastSquaresDifferentiator(c.differentiator_window, c.differentiator_order, c.differentiator_lag),
        window_samples=c.window_samples,
        window_omega=c.window_omega,
        skip_touchdown_samples=c.skip_touchdown_samples,
        liftoff_guard_samples=c.liftoff_guard_samples,
        rolling_feet=c.rolling_feet,
        foot_radius_m=c.foot_radius_m,
        max_joint_gap_s=c.max_joint_gap_s,
        frozen_s=c.frozen_s,
        frozen_gyro_radps=c.frozen_gyro_radps,
        still_window_s=c.still_window_s,
        still_tolerance_rad=c.still_tolerance_rad,
    )
