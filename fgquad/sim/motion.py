"""The base's 6-DoF motion: a path, its time law, a standing height and the gait's sway.

Everything is evaluated as jets of time (value, first and second derivative), so the
velocity, acceleration, angular velocity and angular acceleration are exact. The
orientation is world_R_base = Rz(yaw) Ry(pitch) Rx(roll), with yaw the path heading
(or the turned angle in place) and roll/pitch the sway.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fgquad.sim.path import BasePath, TimeLaw
from fgquad.sim.smooth import Jet


@dataclass(frozen=True)
class SwayOffsets:
    """The sway at N times, in the heading frame: lateral (left +), downward and (if any)
    forward offsets [m], roll and pitch [rad], as jets."""

    lateral: Jet
    down: Jet
    roll: Jet
    pitch: Jet
    forward: Jet | None = None


@dataclass(frozen=True)
class Sway:
    """Sway at gait frequency, ramped in over one cycle from ``on_s`` and out over one
    cycle before ``off_s``. The phase angle is 0 at ``on_s``, when the feet with phase
    offset 0 lift off (see :mod:`fgquad.sim.gait`).
    """

    cycle_s: float
    on_s: float
    off_s: float

    def envelope(self, t: np.ndarray) -> Jet:
        rise = Jet.smoothstep(t, self.on_s, self.cycle_s)
        fall = Jet.smoothstep(t, self.off_s - self.cycle_s, self.cycle_s)
        return rise - fall

    def phase(self, t: np.ndarray) -> Jet:
        """Gait phase angle 2 pi (t - on) / cycle [rad]."""
        w = 2.0 * np.pi / self.cycle_s
        return (Jet.time(t) - self.on_s) * w

    def offsets(self, t: np.ndarray) -> SwayOffsets:
        raise NotImplementedError


@dataclass(frozen=True)
class TrotSway(Sway):
    """Trot: lateral offset and roll follow the gait cycle (one side per half cycle), the
    height and pitch follow the steps (twice per cycle). The amplitudes are signed: a
    positive lateral offset and roll go left in the first half cycle."""

    lateral_m: float = 0.01
    vertical_m: float = 0.005
    roll_rad: float = 0.02
    pitch_rad: float = 0.01

    def offsets(self, t: np.ndarray) -> SwayOffsets:
        env, phase = self.envelope(t), self.phase(t)
        return SwayOffsets(
            lateral=env * phase.sin() * self.lateral_m,
            down=env * (phase * 2.0).cos() * self.vertical_m,
            roll=env * phase.sin() * self.roll_rad,
            pitch=env * (phase * 2.0).sin() * self.pitch_rad,
        )


@dataclass(frozen=True)
class SideSway(TrotSway):
    """Pace and walk: the trot's sway shape, but while the left feet swing (the first half
    cycle) the body shifts to the right, over its support, and rolls left side down (the
    negative amplitudes). The pace's defaults rock it; :data:`SWAYS` gives the walk a
    smaller shift."""

    lateral_m: float = -0.02
    vertical_m: float = 0.005
    roll_rad: float = -0.06
    pitch_rad: float = 0.005


@dataclass(frozen=True)
class BoundSway(Sway):
    """Bound: the body pitches nose up while the front pair swings (the first half
    cycle) and nose down while the rear pair does; it rises and falls with each pair,
    and surges ahead of its path while the rear pair, which drives it, pushes (turning in
    place, the surge draws a small rosette rather than a vertical line)."""

    vertical_m: float = 0.008
    pitch_rad: float = 0.05
    surge_m: float = 0.01

    def offsets(self, t: np.ndarray) -> SwayOffsets:
        env, phase = self.envelope(t), self.phase(t)
        zero = Jet.constant(0.0, np.asarray(t, dtype=float))
        return SwayOffsets(
            lateral=zero,
            down=env * (phase * 2.0).cos() * self.vertical_m,
            roll=zero,
            pitch=env * phase.sin() * -self.pitch_rad,  # Ry(pitch) > 0 is nose down
            forward=env * phase.sin() * self.surge_m,
        )


def _walk_sway(cycle_s: float, on_s: float, off_s: float) -> SideSway:
    return SideSway(cycle_s, on_s, off_s, lateral_m=-0.015, vertical_m=0.003, roll_rad=-0.01, pitch_rad=0.005)


SWAYS: dict[str, Callable[[float, float, float], Sway]] = {"trot": TrotSway, "pace": SideSway, "bound": BoundSway, "walk": _walk_sway}


@dataclass
class BaseMotion:
    """Base state at N times: world_T_base and its exact derivatives (world frame)."""

    stamps_s: np.ndarray
    world_p_base: np.ndarray  # (N, 3) [m]
    world_v_base: np.ndarray  # (N, 3) [m/s]
    world_a_base: np.ndarray  # (N, 3) [m/s^2]
    world_R_base: np.ndarray  # (N, 3, 3)
    world_omega_base: np.ndarray  # (N, 3) angular velocity in world axes [rad/s]
    world_alpha_base: np.ndarray  # (N, 3) angular acceleration in world axes [rad/s^2]
    yaw: np.ndarray  # (N,) [rad]


def _rot_zyx(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    R = np.empty(yaw.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def _angular_rates(yaw: Jet, pitch: Jet, roll: Jet) -> tuple[np.ndarray, np.ndarray]:
    """World angular velocity and acceleration of Rz(yaw) Ry(pitch) Rx(roll).

    omega = yaw' e_z + pitch' u_y + roll' u_x with u_y = Rz e_y, u_x = Rz Ry e_x; the
    acceleration differentiates the unit vectors: u_y' = yaw' e_z x u_y and
    u_x' = (yaw' e_z + pitch' u_y) x u_x.
    """
    cy, sy, cp, sp = np.cos(yaw.v), np.sin(yaw.v), np.cos(pitch.v), np.sin(pitch.v)
    zero = np.zeros_like(cy)
    e_z = np.stack([zero, zero, zero + 1.0], axis=-1)
    u_y = np.stack([-sy, cy, zero], axis=-1)
    u_x = np.stack([cy * cp, sy * cp, -sp], axis=-1)
    w_zy = yaw.d1[:, None] * e_z + pitch.d1[:, None] * u_y
    omega = w_zy + roll.d1[:, None] * u_x
    alpha = (
        yaw.d2[:, None] * e_z
        + pitch.d2[:, None] * u_y
        + pitch.d1[:, None] * np.cross(yaw.d1[:, None] * e_z, u_y)
        + roll.d2[:, None] * u_x
        + roll.d1[:, None] * np.cross(w_zy, u_x)
    )
    return omega, alpha


class BaseTrajectory:
    """world_T_base(t) from a path, a time law, a standing height and sway.

    Args:
        path: the ground path (progress in m, or rad turning in place).
        time_law: progress over time.
        height_m: base height above the stance feet [m].
        sway: the gait's sway, or None for none.
    """

    def __init__(self, path: BasePath, time_law: TimeLaw, height_m: float, sway: Sway | None) -> None:
        self.path = path
        self.time_law = time_law
        self.height_m = float(height_m)
        self.sway = sway

    def evaluate(self, t: np.ndarray) -> BaseMotion:
        """Pose, velocity, acceleration, angular velocity and acceleration at times ``t`` [s]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        # 1. progress along the path and the path's position and heading as jets of t
        s = self.time_law.progress(t)
        ps = self.path.evaluate(np.clip(s.v, 0.0, self.path.length))
        x = s.compose(ps.xy[:, 0], ps.xy_s[:, 0], ps.xy_ss[:, 0])
        y = s.compose(ps.xy[:, 1], ps.xy_s[:, 1], ps.xy_ss[:, 1])
        yaw = s.compose(ps.heading, ps.heading_s, ps.heading_ss)
        z = Jet.constant(self.height_m, t)
        roll = Jet.constant(0.0, t)
        pitch = Jet.constant(0.0, t)
        # 2. gait sway in the heading frame
        if self.sway is not None:
            sway = self.sway.offsets(t)
            x = x - sway.lateral * yaw.sin()
            y = y + sway.lateral * yaw.cos()
            if sway.forward is not None:
                x = x + sway.forward * yaw.cos()
                y = y + sway.forward * yaw.sin()
            z = z - sway.down
            roll, pitch = sway.roll, sway.pitch
        # 3. orientation and its rates
        omega, alpha = _angular_rates(yaw, pitch, roll)
        return BaseMotion(
            stamps_s=t,
            world_p_base=np.stack([x.v, y.v, z.v], axis=1),
            world_v_base=np.stack([x.d1, y.d1, z.d1], axis=1),
            world_a_base=np.stack([x.d2, y.d2, z.d2], axis=1),
            world_R_base=_rot_zyx(yaw.v, pitch.v, roll.v),
            world_omega_base=omega,
            world_alpha_base=alpha,
            yaw=yaw.v,
        )
