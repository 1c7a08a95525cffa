"""World trajectories of the feet: fixed footholds in stance, smooth arcs in swing, slips.

A foot stands on a foothold from its true touchdown to its true lift-off. Footholds are
chosen by a Raibert-like rule: the nominal stance position (under the hip) at the base
pose predicted for the middle of the planned stance. A swing goes from where the foot
lifted off to the next foothold: smoothstep interpolation in xy (zero velocity and
acceleration at both ends) plus ``step_height * sin^2(pi u)`` in z.

A slip moves a stance foot in the world by a displacement over a duration, with the
smoothstep profile; a slip requested while the foot is in the air, or too late in a
stance to finish before lift-off, starts at the foot's next touchdown instead.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from fgquad.config import SlipConfig
from fgquad.errors import ConfigError
from fgquad.sim.gait import GaitSchedule
from fgquad.sim.motion import BaseTrajectory
from fgquad.sim.smooth import step

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AppliedSlip:
    """A slip as simulated: which foot, when, and by how much in the world."""

    foot: str
    start_s: float
    duration_s: float
    world_d_foot: np.ndarray  # (3,) displacement [m]
    stance_index: int  # stance episode of that foot (0 = the initial stance)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


def plan_footholds(
    schedule: GaitSchedule, base: BaseTrajectory, base_p_feet_nominal: np.ndarray, ground_z_m: float = 0.0
) -> list[np.ndarray]:
    """Footholds per foot, one per stance episode, shape (n_swings + 1, 3) each.

    Stance 0 is under the initial pose; stance k >= 1 under the pose at the middle of
    the planned stance (after the last touchdown: half a planned stance after it).
    """
    out = []
    for i, sch in enumerate(schedule.schedules):
        next_lo = np.append(sch.planned_liftoff_s[1:], sch.planned_touchdown_s[-1] + schedule.stance_s)
        t_mid = np.concatenate([[0.0], 0.5 * (sch.planned_touchdown_s + next_lo)])
        motion = base.evaluate(t_mid)
        c, s = np.cos(motion.yaw), np.sin(motion.yaw)
        nx, ny = base_p_feet_nominal[i, 0], base_p_feet_nominal[i, 1]
        footholds = np.stack(
            [motion.world_p_base[:, 0] + c * nx - s * ny, motion.world_p_base[:, 1] + s * nx + c * ny, np.full(len(t_mid), ground_z_m)],
            axis=1,
        )
        out.append(footholds)
    return out


def resolve_slips(slips: list[SlipConfig], schedule: GaitSchedule) -> list[AppliedSlip]:
    """Place each configured slip in a true stance episode of its foot.

    Raises:
        ConfigError: an unknown foot, a zero direction or a non-positive duration.
    """
    out = []
    for cfg in slips:
        if cfg.foot not in schedule.feet:
            raise ConfigError(f"sim.slips: unknown foot '{cfg.foot}' (feet: {', '.join(schedule.feet)})")
        direction = np.asarray(cfg.direction_xy, dtype=float)
        if direction.shape != (2,) or np.linalg.norm(direction) < 1e-9 or cfg.duration_s <= 0.0:
            raise ConfigError("sim.slips: direction_xy must be a nonzero 2-vector and duration_s positive")
        i = schedule.feet.index(cfg.foot)
        sch = schedule.schedules[i]
        ep = schedule.episodes(np.array([cfg.start_s]), i)
        k = int(ep.swing[0]) + 1  # the stance at start_s, or the one after the swing at start_s
        start = cfg.start_s
        fits = not ep.in_swing[0] and start + cfg.duration_s <= float(ep.end_s[0])
        if not fits:
            k += 0 if ep.in_swing[0] else 1
            if k > sch.n_swings:
                log.warning("slip of %s at %.2f s: no later stance, ignored", cfg.foot, cfg.start_s)
                continue
            start = float(sch.touchdown_s[k - 1])
        d = np.append(direction / np.linalg.norm(direction) * cfg.distance_m, 0.0)
        out.append(AppliedSlip(cfg.foot, start, cfg.duration_s, d, k))
    return out


class FootTrajectories:
    """world_p_foot(t) for every foot.

    Args:
        schedule: true timing.
        footholds: per foot, one foothold per stance episode (see :func:`plan_footholds`).
        slips: slips already placed in stance episodes.
        step_height_m: swing apex height above the straight lift-off-to-touchdown line [m].
    """

    def __init__(self, schedule: GaitSchedule, footholds: list[np.ndarray], slips: list[AppliedSlip], step_height_m: float) -> None:
        self.schedule = schedule
        self.footholds = footholds
        self.step_height_m = float(step_height_m)
        self._slips = [[s for s in slips if s.foot == name] for name in schedule.feet]
        self.liftoff_points = [self._stance_position(i, np.arange(sch.n_swings), sch.liftoff_s) for i, sch in enumerate(schedule.schedules)]

    def _stance_position(self, foot: int, stance: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Position in stance episode ``stance`` at time ``t`` (foothold plus slips), (N, 3)."""
        p = self.footholds[foot][stance].copy()
        for slip in self._slips[foot]:
            mine = stance == slip.stance_index
            if np.any(mine):
                p[mine] += step((t[mine] - slip.start_s) / slip.duration_s)[:, None] * slip.world_d_foot
        return p

    def world_p_feet(self, t: np.ndarray) -> np.ndarray:
        """Foot positions in the world [m], shape (N, n_feet, 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.empty((len(t), len(self.schedule.feet), 3))
        for i in range(len(self.schedule.feet)):
            ep = self.schedule.episodes(t, i)
            stance = ~ep.in_swing
            out[stance, i] = self._stance_position(i, ep.swing[stance] + 1, t[stance])
            sw = ep.in_swing
            if np.any(sw):
                j = ep.swing[sw]
                u = (t[sw] - ep.start_s[sw]) / (ep.end_s[sw] - ep.start_s[sw])
                p0 = self.liftoff_points[i][j]
                p1 = self.footholds[i][j + 1]
                p = p0 + step(u)[:, None] * (p1 - p0)
                p[:, 2] += self.step_height_m * np.sin(np.pi * u) ** 2
                out[sw, i] = p
        return out
