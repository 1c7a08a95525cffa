"""Leg velocity: base velocity from the stance legs (Jacobian or the paper's eq. 3), with covariance.

The base position by the paper's Algorithms 1 and 2 lives with ``kin``
(:mod:`fgquad.estimators.leg_position`); the chain kinematics next to the robot model
(:mod:`fgquad.robot.kinematics`).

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
import math
import operator
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from fgquad.frontend.differentiator import LeastSquaresDifferentiator
from fgquad.frontend.leg_kernels import (
    fuse_kernel,
    jacobian_velocity_kernel,
    leg_sample_kernel,
    roll_kernel,
    slope_derivative_kernel,
)
from fgquad.measurements import JointState, all_finite
from fgquad.robot.kinematics import chain_kinematics

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)

METHODS = ("jacobian", "window")
# Joint stillness: the largest range of one joint over the window that encoder noise alone gives, in
# encoder sigmas. Over 12 joints the largest range of 10 (40) Gaussian samples, 0.1 s at 100 (400) Hz,
# has a median of 4.4 (5.4) sigma and exceeds 7 sigma in 0.04 % (0.7 %) of the windows (Monte Carlo);
# a fixed 5 mrad (5 sigma of a 1 mrad encoder) called a still robot moving in 21 % of the samples of
# the default simulation.
STILL_NOISE_SIGMAS = 7.0


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis of (..., 3) arrays (numpy's cross is ~20x slower on small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


@dataclass(slots=True)
class LegVelocity:
    """Base velocity from the stance legs.

    Attributes:
        stamp_s: stamp of the joint sample that produced it [s].
        base_v: base linear velocity in the base frame [m/s], fused over ``feet``.
        covariance: (3, 3) of ``base_v``.
        feet: the stance feet used.
        foot_v: (m, 3) each stance foot's own estimate of ``base_v`` (base frame), rows in
            ``feet`` order [m/s] (:attr:`per_foot_v` by name).
        foot_cov: (m, 3, 3) the covariance of each, gyro noise included (:attr:`per_foot_cov`).
        method: ``"jacobian"`` or ``"window"``.
        delay_s: the velocity is that of ``stamp_s − delay_s`` (the differentiator's lag,
            half the window for eq. 3) [s].
    """

    stamp_s: float
    base_v: np.ndarray
    covariance: np.ndarray
    feet: tuple[str, ...]
    foot_v: np.ndarray
    foot_cov: np.ndarray
    method: str
    delay_s: float = 0.0

    @property
    def per_foot_v(self) -> dict[str, np.ndarray]:
        """Each stance foot's own base velocity, by foot name."""
        return dict(zip(self.feet, self.foot_v))

    @property
    def per_foot_cov(self) -> dict[str, np.ndarray]:
        """Each stance foot's base-velocity covariance, by foot name."""
        return dict(zip(self.feet, self.foot_cov))


@dataclass(slots=True)
class KinematicSample:
    """One accepted joint sample, as the position algorithms consume it.

    Attributes:
        stamp_s: joint stamp [s].
        base_p_feet: (F, 3) world-fixed foot points in the base frame (anchors) [m].
        stance: (F,) feet in stance for more than ``skip_touchdown_samples`` samples.
        contiguous: follows the previous accepted sample without a restart.
        world_R_base: the orientation given with the sample, or None.
        q: the joint configuration of the sample (pinocchio order), or None.
    """

    stamp_s: float
    base_p_feet: np.ndarray
    stance: np.ndarray
    contiguous: bool
    world_R_base: np.ndarray | None = None
    q: np.ndarray | None = None


@dataclass(slots=True)
class _Sample:
    """One joint sample's kinematics, as arrays for the compiled per-sample steps."""

    stamp_s: float
    q: np.ndarray  # (nq,) pinocchio order
    omega: np.ndarray  # (3,) base angular velocity, base frame
    contact: np.ndarray  # (F, 3) foot material point c (p − r u, or p)
    jac: np.ndarray  # (F, n_leg, 6) the foot frame's Jacobian over the leg joints, by column (read for stance feet only)
    up: np.ndarray  # (3,) world up in the base frame
    anchors: np.ndarray | None  # (F, 3) world-fixed points a = c − s (set by _roll)
    stance: list[bool]  # (F,)
    qd: np.ndarray | None  # logged joint velocities, pinocchio order
    world_R_base: np.ndarray | None = None
    stance_array: np.ndarray | None = None  # ``stance`` as an (F,) bool array, for the kernels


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
            moved more than the tolerance over the window; the tolerance is at least
            ``STILL_NOISE_SIGMAS`` encoder sigmas, so that encoder noise alone does not read as motion.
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
        self._cols_list = [c.tolist() for c in self._cols]
        # each leg's Jacobian columns: a slice when they are consecutive (the usual case), else the indices
        self._col_index = [slice(c[0], c[-1] + 1) if cl == list(range(cl[0], cl[-1] + 1)) else c for c, cl in zip(self._cols, self._cols_list)]
        self._frame_ids = [f.frame_id for f in robot.feet]
        self._cols_array = np.array(self._cols_list, dtype=np.int64)  # (F, n_leg)
        chains = robot.foot_chains()  # None: pinocchio computes the kinematics
        self._chains = None if chains is None else (
            chains.q_index, chains.joint_R, chains.joint_t, chains.axis_kind, chains.axis, chains.frame_R, chains.frame_t
        )
        self.sigma_q = float(encoder_sigma_rad)
        self.sigma_qd = float(joint_velocity_sigma_radps)
        self.sigma_w = float(gyro_sigma_radps)
        self.floor_var = float(velocity_floor_mps) ** 2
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
        self._radius_list = self.radius.tolist()
        self.max_gap_s = float(max_joint_gap_s)
        self.frozen_s = float(frozen_s)
        self.frozen_gyro = float(frozen_gyro_radps)
        self.still_window_s = float(still_window_s)
        self.still_tol = max(float(still_tolerance_rad), STILL_NOISE_SIGMAS * float(encoder_sigma_rad))
        self._history: deque[_Sample] = deque(maxlen=max(self.diff.window, self.window_samples + 1) + self.guard)
        # the stamps and positions of the history's samples as rings (sample k in row k % H), for the differentiator
        self._ring_t = np.zeros(self._history.maxlen)
        self._ring_q = np.zeros((self._history.maxlen, robot.nq))
        self._pushed = 0
        self._still: deque[tuple[float, np.ndarray]] = deque()
        n_feet = len(self.foot_names)
        self._no_roll = np.zeros((n_feet, 3))
        self._run = [0] * n_feet  # consecutive contiguous stance samples, per foot
        self._rolled = self._no_roll  # (F, 3) s: rolling travel since touchdown, base axes
        self._last_stamp: float | None = None
        self._last_positions: list[float] | None = None
        self._unchanged_since: float | None = None
        self._unchanged_gyro = 0.0
        self._frozen = False
        self._restart = True
        self.base_p_feet = np.full((n_feet, 3), np.nan)
        self.last_sample: KinematicSample | None = None
        self._counters: Counter[str] = Counter()
        # the Jacobian method on the compiled chains with the differentiator's line (the defaults) runs every step of a
        # sample in one compiled call (_update_compiled), its history in rings; any other setting, the Python path
        self._compiled = self.method == "jacobian" and self._chains is not None and self.diff.order == 1
        H = self._history.maxlen if self._compiled else 1
        n_leg = len(self._cols_list[0])
        self._rings = (  # stamps, q, contact points, Jacobians, up, ω, stance, logged q̇ and whether there was one
            self._ring_t, self._ring_q, np.zeros((H, n_feet, 3)), np.zeros((H, n_feet, n_leg, 6)), np.zeros((H, 3)),
            np.zeros((H, 3)), np.zeros((H, n_feet), dtype=np.bool_), np.zeros((H, robot.nq)), np.zeros(H, dtype=np.bool_),
        )
        self._counts = np.zeros(2, dtype=np.int64)  # samples pushed, samples in the history (compiled path)
        self._run_array = np.zeros(n_feet, dtype=np.int64)
        self._rolled_array = np.zeros((n_feet, 3))
        self._recent: deque[tuple[float, np.ndarray, np.ndarray | None, np.ndarray]] = deque(maxlen=self.guard + 1)
        self._no_qd = np.zeros(robot.nq)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile the kernels (or load them from numba's disk cache) now rather than on the first samples."""
        q = np.zeros(self.robot.nq)
        stance = [True] * len(self.foot_names)
        a = self._kinematics(0.0, q, np.zeros(3), _UP.copy(), stance, None)
        b = self._kinematics(0.01, q, np.zeros(3), _UP.copy(), stance, None)
        roll_kernel(np.array(stance), np.array(stance), b.contact, b.jac, a.jac, q, q, self._cols_array, a.omega, b.omega, a.up, b.up,
                     self._no_roll, self.radius, 0.01)  # fmt: skip
        feet = np.zeros(1, dtype=np.int64)
        if self._compiled:  # on copies of the state: the warm-up leaves none behind
            self._sample_kernel(0.0, q, np.zeros(3), _UP.copy(), np.array(stance), None, True, tuple(r.copy() for r in self._rings),
                                self._counts.copy(), self._run_array.copy(), self._rolled_array.copy())  # fmt: skip
        if self.method == "jacobian":
            jacobian_velocity_kernel(feet, b.jac, b.contact, b.up, self.radius, self.rolling, self._cols_array, q, b.omega, 1.0, 1.0, 1.0)
            slope_derivative_kernel(np.arange(2.0), np.zeros((2, self.robot.nq)), 1, 2, 0)
        else:
            fuse_kernel(np.zeros((1, 3)), np.array([(1.0, 0.0, 0.0, 1.0, 0.0, 1.0)]), np.zeros((1, 3)), 1.0, 1.0)

    # ------------------------------------------------------------------ interface

    def update(
        self,
        joints: JointState,
        base_omega: np.ndarray,
        stance: dict[str, bool] | np.ndarray,
        world_R_base: np.ndarray | None = None,
        q: np.ndarray | None = None,
    ) -> LegVelocity | None:
        """Consume one joint sample; return the base velocity or None.

        Args:
            joints: encoder reading (positions by name; velocities used when present).
            base_omega: base angular velocity in the base frame [rad/s] (bias-corrected gyro
                rotated by base_R_imu).
            stance: foot name -> in stance, feet not named in swing; or the flags as a bool array in
                ``foot_names`` order (read now, not kept).
            world_R_base: current base orientation, for world up in the base frame (rolling
                feet); None: up is taken as the base z axis.
            q: ``joints.positions`` in pinocchio order when the caller has it already
                (``robot.q_from_named``); None: computed here. Kept, not copied: the caller must
                not write into it afterwards.

        Returns:
            None when no foot qualifies, the history is too short, or the sample was
            rejected (see :meth:`summary`).
        """
        self.last_sample = None
        if self._compiled:
            out = self._update_compiled(joints, base_omega, stance, world_R_base, q)
        else:
            sample = self._accept(joints, base_omega, stance, world_R_base, q)
            if sample is None:
                return None
            self._counters["samples"] += 1
            out = self._jacobian_velocity() if self.method == "jacobian" else self._window_velocity()
        if out is not None:
            self._counters["outputs"] += 1
            self._counters["foot_velocities"] += len(out.feet)
        return out

    def joints_still(self) -> bool:
        """True if no joint moved more than ``still_tolerance_rad`` over the last ``still_window_s`` (from the newest
        sample at least that old)."""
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
        self, joints: JointState, base_omega: np.ndarray, stance: dict[str, bool] | np.ndarray, world_R_base: np.ndarray | None,
        q: np.ndarray | None = None,
    ) -> _Sample | None:
        admitted = self._admit(joints, base_omega, world_R_base, q)
        if admitted is None:
            return None
        t, q, omega, qd, R, up = admitted
        stance_mask = self._stance_flags(stance).tolist()
        sample = self._kinematics(t, q, omega.copy(), up, stance_mask, qd)
        sample.world_R_base = R
        sample.stance_array = np.array(stance_mask)
        if self._restart:
            self._history.clear()
            self._run = [0] * len(self._run)
            self._counters["history_restarts"] += 1
            self._restart = False
        self._roll(sample)
        self._run = [r + 1 if s else 0 for r, s in zip(self._run, stance_mask)]
        self._history.append(sample)
        row = self._pushed % self._ring_t.shape[0]
        self._ring_t[row] = t
        self._ring_q[row] = q
        self._pushed += 1
        self._remember_still(t, q)
        self.base_p_feet = sample.anchors
        G = self.guard
        if len(self._history) > G:
            at = self._history[-1 - G]
            min_run = G + self.skip_touchdown
            stance_now = np.array([r > min_run for r in self._run])
            self.last_sample = KinematicSample(at.stamp_s, at.anchors, stance_now, len(self._history) > G + 1, at.world_R_base, at.q)
        return sample

    def _admit(
        self, joints: JointState, base_omega: np.ndarray, world_R_base: np.ndarray | None, q: np.ndarray | None
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray] | None:
        """The checks a joint sample passes before its kinematics (finite, later than the last, encoders not frozen; a
        gap restarts the history): (t, q, ω, logged q̇ or None, world_R_base or None, world up in the base frame), or
        None when rejected (counted)."""
        t = float(joints.stamp_s)
        positions = np.asarray(joints.positions, float)
        omega = np.asarray(base_omega, float)
        if not (all_finite(positions) and all_finite(omega) and math.isfinite(t)):
            self._counters["rejected_nonfinite"] += 1
            return None
        if self._last_stamp is not None and t <= self._last_stamp:
            self._counters["rejected_stamp"] += 1
            return None
        if self._is_frozen(t, positions, omega.tolist()):
            self._counters["frozen_samples"] += 1
            self._last_stamp = t
            return None
        if self._last_stamp is not None and t - self._last_stamp > self.max_gap_s:
            self._counters["joint_gaps"] += 1
            self._restart = True
        self._last_stamp = t
        if q is None:
            q = self.robot.q_from_named(joints.names, positions)
        qd = None
        if joints.velocities is not None and all_finite(joints.velocities):
            qd = self.robot.q_from_named(joints.names, np.asarray(joints.velocities, float))
        R = None if world_R_base is None else np.asarray(world_R_base, float)
        up = _UP if R is None else R[2].copy()  # = world_R_baseᵀ e_z
        return t, q, omega, qd, R, up

    def _update_compiled(
        self, joints: JointState, base_omega: np.ndarray, stance: dict[str, bool] | np.ndarray, world_R_base: np.ndarray | None,
        q: np.ndarray | None,
    ) -> LegVelocity | None:
        """:meth:`_accept` and :meth:`_jacobian_velocity` with every per-sample step in one compiled call
        (``leg_kernels.leg_sample_kernel``), on the same checks (:meth:`_admit`) and with the same results."""
        admitted = self._admit(joints, base_omega, world_R_base, q)
        if admitted is None:
            return None
        t, q, omega, qd, R, up = admitted
        restart, self._restart = self._restart, False
        if restart:
            self._counters["history_restarts"] += 1
        status, anchors, stance_now, feet, v, cov, per_v, per_cov, delay = self._sample_kernel(
            t, q, omega, up, self._stance_flags(stance), qd, restart, self._rings, self._counts, self._run_array,
            self._rolled_array,
        )
        self._remember_still(t, q)
        self.base_p_feet = anchors
        recent = self._recent
        recent.append((t, anchors, R, q))
        G = self.guard
        n = int(self._counts[1])
        if n > G:
            at_t, at_anchors, at_R, at_q = recent[-1 - G]
            self.last_sample = KinematicSample(at_t, at_anchors, stance_now, n > G + 1, at_R, at_q)
        self._counters["samples"] += 1
        if status != 0:
            self._counters[("", "warming_up", "no_stance", "no_logged_velocity")[status]] += 1
            return None
        return self._leg_velocity(t, tuple(feet.tolist()), v, cov, per_v, per_cov, delay, "jacobian")

    def _stance_flags(self, stance: dict[str, bool] | np.ndarray) -> np.ndarray:
        """:meth:`update`'s ``stance`` as a bool array in ``foot_names`` order (an array is taken as it is)."""
        if type(stance) is np.ndarray:
            return stance
        return np.array([bool(stance.get(f, False)) for f in self.foot_names], dtype=np.bool_)

    def _sample_kernel(self, t: float, q: np.ndarray, omega: np.ndarray, up: np.ndarray, stance: np.ndarray,
                       qd: np.ndarray | None, restart: bool, rings: tuple[np.ndarray, ...], counts: np.ndarray,
                       run: np.ndarray, rolled: np.ndarray) -> tuple:
        return leg_sample_kernel(
            t, q, omega, up, stance, self._no_qd if qd is None else qd, qd is not None, restart, self.radius, self.rolling,
            *self._chains, self._cols_array, *rings, counts, run, rolled, self.guard, self.skip_touchdown, self.diff.window,
            self.diff.lag_samples, self.sigma_qd**2, self.sigma_q**2, self.floor_var, self.sigma_w**2,
        )

    def _remember_still(self, t: float, q: np.ndarray) -> None:
        """The joint positions over the last ``still_window_s``, for :meth:`joints_still`."""
        still = self._still
        still.append((t, q))
        # the oldest sample kept is the newest one at least the window old, so that the samples span the window
        # whatever the stamps' jitter (kept only within the window, jittered stamps rarely spanned all of it)
        while len(still) > 2 and t - still[1][0] >= self.still_window_s - 1e-9:
            still.popleft()

    def _is_frozen(self, t: float, positions: np.ndarray, omega: list[float]) -> bool:
        """Frozen encoders: positions unchanged for ``frozen_s`` while the gyro shows motion."""
        current = positions.tolist()
        unchanged = self._last_positions is not None and current == self._last_positions
        self._last_positions = current
        if not unchanged:
            if self._frozen:  # moving again: what came before is stale
                self._frozen = False
                self._restart = True
            self._unchanged_since = None
            self._unchanged_gyro = 0.0
            return False
        if self._unchanged_since is None:
            self._unchanged_since = self._last_stamp if self._last_stamp is not None else t
        self._unchanged_gyro = max(self._unchanged_gyro, max(map(abs, omega)))
        if not self._frozen and t - self._unchanged_since >= self.frozen_s - 1e-9 and self._unchanged_gyro >= self.frozen_gyro:
            self._frozen = True
            self._counters["frozen_episodes"] += 1
            log.debug("encoders frozen since %.3f s", self._unchanged_since)
        return self._frozen

    def _kinematics(
        self, t: float, q: np.ndarray, omega: np.ndarray, up: np.ndarray, stance: list[bool], qd: np.ndarray | None
    ) -> _Sample:
        if self._chains is not None:
            contact, jac = chain_kinematics(q, up, self.radius, self.rolling, *self._chains)
        else:
            contact, jac = self._pinocchio_kinematics(q, up, stance)
        return _Sample(t, q, omega, contact, jac, up, None, stance, qd)

    def _pinocchio_kinematics(self, q: np.ndarray, up: np.ndarray, stance: list[bool]) -> tuple[np.ndarray, np.ndarray]:
        """:func:`chain_kinematics` by pinocchio, for joints it does not model."""
        pin, model, data = self._pin, self.robot.model, self.robot.data
        pin.computeJointJacobians(model, data, q)
        frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        ux, uy, uz = up.tolist()
        jac = np.zeros((len(self._frame_ids), len(self._cols_list[0]), 6))
        contact = np.empty((len(self._frame_ids), 3))
        for i, (fid, cols, r, on) in enumerate(zip(self._frame_ids, self._col_index, self._radius_list, stance)):
            if on:  # only a stance foot's Jacobian is ever read (rolling needs stance at both samples, the velocity a stance run)
                jac[i] = pin.getFrameJacobian(model, data, fid, frame)[:, cols].T
            px, py, pz = pin.updateFramePlacement(model, data, fid).translation.tolist()  # no updateFramePlacements of every frame
            contact[i] = (px - r * ux, py - r * uy, pz - r * uz) if self.rolling else (px, py, pz)
        return contact, jac

    def _contact_jacobian(self, sample: _Sample, foot: int) -> list[tuple[float, float, float]]:
        """The columns of J_c, the Jacobian of the foot's material contact point: J_p + r [u]× J_ω (rolling), else J_p."""
        cols = sample.jac[foot].tolist()
        if not self.rolling:
            return [(c[0], c[1], c[2]) for c in cols]
        r = self._radius_list[foot]
        ux, uy, uz = sample.up.tolist()
        out = []
        for c0, c1, c2, c3, c4, c5 in cols:
            out.append((c0 + r * (uy * c5 - uz * c4), c1 + r * (uz * c3 - ux * c5), c2 + r * (ux * c4 - uy * c3)))
        return out

    def _roll(self, sample: _Sample) -> None:
        """Integrate each stance foot's rolling travel s; anchors a = c − s (:func:`_roll_kernel`)."""
        prev = self._history[-1] if self._history else None
        if not self.rolling or prev is None or not any(map(operator.and_, sample.stance, prev.stance)):
            self._rolled = self._no_roll
            sample.anchors = sample.contact
            return
        sample.anchors, self._rolled = roll_kernel(
            sample.stance_array, prev.stance_array, sample.contact, sample.jac, prev.jac, sample.q, prev.q, self._cols_array,
            prev.omega, sample.omega, prev.up, sample.up, self._rolled, self.radius, sample.stamp_s - prev.stamp_s,
        )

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
            lag = self.diff.lag_samples
            if self.diff.order == 1:  # the window's line, on the rings (the newest sample is number _pushed - 1)
                qd, gain = slope_derivative_kernel(self._ring_t, self._ring_q, self._pushed - 1 - G, n, lag)
            else:
                window = [hist[j] for j in range(len(hist) - G - n, len(hist) - G)]
                c = self.diff.weights([s.stamp_s for s in window])
                qd, gain = c @ np.array([s.q for s in window]), float(c @ c)
            qd_var = self.sigma_q**2 * gain
            at, need = hist[len(hist) - 1 - G - lag], n
        min_run = need + G + self.skip_touchdown
        feet = [i for i, r in enumerate(self._run) if r >= min_run]
        if not feet:
            self._counters["no_stance"] += 1
            return None
        if qd is None:  # the sample G back had no finite logged velocities
            self._counters["no_logged_velocity"] += 1
            return None
        v, cov, per_v, per_cov = jacobian_velocity_kernel(
            np.array(feet, dtype=np.int64), at.jac, at.contact, at.up, self.radius, self.rolling, self._cols_array,
            np.asarray(qd, float), at.omega, qd_var, self.floor_var, self.sigma_w**2,
        )
        return self._leg_velocity(latest.stamp_s, feet, v, cov, per_v, per_cov, latest.stamp_s - at.stamp_s, "jacobian")

    def _window_velocity(self) -> LegVelocity | None:
        hist, G = self._history, self.guard
        n = self.window_samples
        if len(hist) < n + 1 + G:
            self._counters["warming_up"] += 1
            return None
        min_run = n + 1 + G + self.skip_touchdown
        feet = [i for i, r in enumerate(self._run) if r >= min_run]
        if not feet:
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
            rot = cross(np.array(last.omega), levers)
            gyro_var = self.sigma_w**2
        per_v = -((last.anchors[feet] - first.anchors[feet]) / dt + rot)
        var, dt2 = self.sigma_q**2, dt**2
        per_enc = []
        for i in feet:  # σ² (J_k J_kᵀ + J_{k−n} J_{k−n}ᵀ) / Δt²
            gram1, gram0 = _scaled_gram(self._contact_jacobian(last, i), 1.0), _scaled_gram(self._contact_jacobian(first, i), 1.0)
            per_enc.append(tuple(var * (a + b) / dt2 for a, b in zip(gram1, gram0)))
        delay = hist[-1].stamp_s - 0.5 * (first.stamp_s + last.stamp_s)
        per_v = np.ascontiguousarray(per_v)
        v, cov, per_cov = fuse_kernel(per_v, np.array(per_enc), np.ascontiguousarray(levers), gyro_var, self.floor_var)
        return self._leg_velocity(hist[-1].stamp_s, feet, v, cov, per_v, per_cov, delay, "window")

    # ------------------------------------------------------------------ 3. fusion

    def _leg_velocity(
        self, stamp_s: float, feet: list[int], v: np.ndarray, cov: np.ndarray, per_v: np.ndarray, per_cov: np.ndarray,
        delay_s: float, method: str,
    ) -> LegVelocity:
        names = tuple(self.foot_names[i] for i in feet)
        return LegVelocity(stamp_s, v, cov, names, per_v, per_cov, method, float(delay_s))


_UP = np.array([0.0, 0.0, 1.0])


def _scaled_gram(columns: list[tuple[float, float, float]], scale: float) -> tuple[float, ...]:
    """scale · J Jᵀ for a 3xn Jacobian J given by its columns, as the upper triangle (00, 01, 02, 11, 12, 22)."""
    s00 = s01 = s02 = s11 = s12 = s22 = 0.0
    for x, y, z in columns:
        s00 += x * x
        s01 += x * y
        s02 += x * z
        s11 += y * y
        s12 += y * z
        s22 += z * z
    return scale * s00, scale * s01, scale * s02, scale * s11, scale * s12, scale * s22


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
