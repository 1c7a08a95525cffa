"""Gait schedules: planned and true (jittered) lift-off and touchdown times per foot.

A periodic gait is one cycle T = swing + stance per foot, each foot lifting off at
``start + (offset + k) T`` with its phase offset in cycles. The offsets of each pattern
come from the signs of the nominal foot positions, so no foot names are assumed:

- trot: diagonal pairs (sign of x * y), half a cycle apart;
- pace: lateral pairs (sign of y), left first, half a cycle apart;
- bound: front and rear pairs (sign of x), front first, half a cycle apart;
- walk: one foot at a time in the lateral sequence left hind, left front, right hind,
  right front at 0, 1/4, 1/2, 3/4 of a cycle (one foot per quadrant; swing <= T / 4).

The true lift-off and touchdown of every step are the planned ones plus offsets drawn
from N(0, jitter), clipped to keep every swing and stance positive; the kinematics and
the foot sensors follow the true timing, the gait plan the planned one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgquad.errors import RobotError

_EPS_S = 1e-9  # planned events sit on sensor stamps; compare with a tolerance

PATTERNS = ("trot", "walk", "pace", "bound")
# walk: (is left, is hind) -> phase offset, lateral sequence LH, LF, RH, RF
_WALK_OFFSETS = {(True, True): 0.0, (True, False): 0.25, (False, True): 0.5, (False, False): 0.75}


def _planar(base_p_feet_nominal: np.ndarray, pattern: str) -> np.ndarray:
    xy = np.asarray(base_p_feet_nominal, dtype=float)[:, :2]
    if np.any(np.abs(xy) < 1e-6):
        raise RobotError(f"{pattern} needs every nominal foot off the body axes (nonzero x and y)")
    return xy


def _two_groups(groups: np.ndarray, pattern: str, what: str) -> np.ndarray:
    if groups.min() == groups.max():
        raise RobotError(f"{pattern} needs feet on both {what}")
    return groups


def trot_pairs(base_p_feet_nominal: np.ndarray) -> np.ndarray:
    """Pair index (0 or 1) per foot: diagonal feet share the sign of x * y.

    Raises:
        RobotError: a foot on a body axis, or a pair left empty.
    """
    xy = _planar(base_p_feet_nominal, "trot")
    return _two_groups((xy[:, 0] * xy[:, 1] < 0.0).astype(int), "trot", "diagonals")


def phase_offsets(pattern: str, base_p_feet_nominal: np.ndarray) -> np.ndarray:
    """Each foot's lift-off phase in cycles, in [0, 1), for one of :data:`PATTERNS`.

    Raises:
        RobotError: an unknown pattern, a foot on a body axis, a pair left empty, or
            (walk) not exactly one foot per quadrant.
    """
    if pattern == "trot":
        return 0.5 * trot_pairs(base_p_feet_nominal)
    if pattern not in PATTERNS:
        raise RobotError(f"unknown gait pattern '{pattern}' (known: {', '.join(PATTERNS)})")
    xy = _planar(base_p_feet_nominal, pattern)
    left, hind = xy[:, 1] > 0.0, xy[:, 0] < 0.0
    if pattern == "pace":
        return 0.5 * _two_groups((~left).astype(int), pattern, "sides")
    if pattern == "bound":
        return 0.5 * _two_groups(hind.astype(int), pattern, "ends (front and rear)")
    quadrants = list(zip(left.tolist(), hind.tolist()))
    if len(set(quadrants)) != len(quadrants) or len(quadrants) != 4:
        raise RobotError("walk needs four feet, one in each quadrant of the base (front/rear x left/right)")
    return np.array([_WALK_OFFSETS[q] for q in quadrants])


@dataclass(frozen=True)
class FootSchedule:
    """Swings of one foot, in order: planned and true lift-off and touchdown times [s]."""

    planned_liftoff_s: np.ndarray
    planned_touchdown_s: np.ndarray
    liftoff_s: np.ndarray
    touchdown_s: np.ndarray

    @property
    def n_swings(self) -> int:
        return len(self.liftoff_s)


@dataclass(frozen=True)
class Episodes:
    """Where times fall in one foot's schedule.

    ``swing`` is the index of the latest lift-off at or before each time (-1 before the
    first); ``in_swing`` tells whether that swing is still going on. When not in swing
    the foot is in stance episode ``swing + 1``, between ``start_s`` and ``end_s``.
    """

    swing: np.ndarray
    in_swing: np.ndarray
    start_s: np.ndarray
    end_s: np.ndarray


class GaitSchedule:
    """Per-foot schedules with queries for the plan and the true contact.

    Args:
        feet: foot names.
        schedules: one :class:`FootSchedule` per foot.
        swing_s, stance_s: planned swing and stance durations [s].
        duration_s: log duration; bounds the last stance for the plan's phase.
    """

    def __init__(self, feet: tuple[str, ...], schedules: list[FootSchedule], swing_s: float, stance_s: float, duration_s: float) -> None:
        self.feet = tuple(feet)
        self.schedules = schedules
        self.swing_s = float(swing_s)
        self.stance_s = float(stance_s)
        self.duration_s = float(duration_s)

    @classmethod
    def periodic(
        cls,
        feet: tuple[str, ...],
        offsets: np.ndarray,
        start_s: float,
        stop_s: float,
        swing_s: float,
        stance_s: float,
        touchdown_jitter_s: float,
        liftoff_jitter_s: float,
        duration_s: float,
        rng: np.random.Generator,
    ) -> GaitSchedule:
        """A periodic gait from ``start_s`` until every foot has landed once more after ``stop_s``.

        Foot i lifts off at ``start_s + (offsets[i] + k) T``, T = swing + stance, for
        k = 0 .. n - 1. Every foot makes the same number n of steps, chosen so that each
        foot's last stance has its middle after the base stops (``stop_s``), i.e. the
        robot ends on its nominal stance. The jitter is drawn foot by foot, lift-offs then
        touchdowns.

        Args:
            offsets: per foot, the lift-off phase in cycles (see :func:`phase_offsets`).
        """
        offsets = np.asarray(offsets, dtype=float)
        if np.any(offsets < 0.0) or np.any(offsets >= 1.0):
            raise RobotError("gait phase offsets must lie in [0, 1) cycles")
        cycle = swing_s + stance_s
        first_mid_stance = start_s + float(offsets.min()) * cycle + swing_s + stance_s / 2
        n = max(1, int(np.ceil((stop_s - first_mid_stance) / cycle)) + 1)
        limit = 0.4 * min(swing_s, stance_s)
        schedules = []
        for offset in offsets:
            lo = start_s + offset * cycle + cycle * np.arange(n)
            td = lo + swing_s
            d_lo = np.clip(rng.normal(0.0, 1.0, n) * liftoff_jitter_s, -limit, limit)
            d_td = np.clip(rng.normal(0.0, 1.0, n) * touchdown_jitter_s, -limit, limit)
            schedules.append(FootSchedule(lo, td, lo + d_lo, td + d_td))
        return cls(feet, schedules, swing_s, stance_s, duration_s)

    @property
    def end_s(self) -> float:
        """The last true touchdown [s]."""
        return max(float(s.touchdown_s[-1]) for s in self.schedules if s.n_swings)

    @property
    def n_steps(self) -> int:
        return sum(s.n_swings for s in self.schedules)

    def episodes(self, t: np.ndarray, foot: int, planned: bool = False) -> Episodes:
        """Locate times ``t`` in the schedule of foot index ``foot`` (true or planned timing)."""
        sch = self.schedules[foot]
        lo = sch.planned_liftoff_s if planned else sch.liftoff_s
        td = sch.planned_touchdown_s if planned else sch.touchdown_s
        eps = _EPS_S if planned else 0.0
        t = np.asarray(t, dtype=float)
        j = np.searchsorted(lo - eps, t, side="right") - 1
        jc = np.clip(j, 0, None)
        in_swing = (j >= 0) & (t < td[jc] - eps)
        stance_start = np.where(j >= 0, td[jc], 0.0)
        nxt = j + 1
        stance_end = np.where(nxt < len(lo), lo[np.clip(nxt, None, len(lo) - 1)], np.inf)
        start = np.where(in_swing, lo[jc], stance_start)
        end = np.where(in_swing, td[jc], stance_end)
        return Episodes(j, in_swing, start, end)

    def planned(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Planned stance (N, F) bool and phase (N, F) in [0, 1) within the current stance or swing."""
        t = np.asarray(t, dtype=float)
        stance = np.empty((len(t), len(self.feet)), dtype=bool)
        phase = np.empty((len(t), len(self.feet)))
        last_s = max(self.duration_s, float(t.max(initial=0.0))) + 1e-6  # bounds the final stance
        for i in range(len(self.feet)):
            ep = self.episodes(t, i, planned=True)
            end = np.minimum(ep.end_s, last_s)
            stance[:, i] = ~ep.in_swing
            phase[:, i] = np.clip((t - ep.start_s) / np.maximum(end - ep.start_s, 1e-9), 0.0, 1.0 - 1e-9)
        return stance, phase

    def contact(self, t: np.ndarray) -> np.ndarray:
        """True contact (N, F) bool."""
        t = np.asarray(t, dtype=float)
        return np.stack([~self.episodes(t, i).in_swing for i in range(len(self.feet))], axis=1)

    def touchdown_offsets_s(self, until_s: float = np.inf) -> np.ndarray:
        """True minus planned touchdown per step planned before ``until_s``, all feet [s]."""
        return np.concatenate([(s.touchdown_s - s.planned_touchdown_s)[s.planned_touchdown_s <= until_s] for s in self.schedules])

    def liftoff_offsets_s(self, until_s: float = np.inf) -> np.ndarray:
        """True minus planned lift-off per step planned before ``until_s``, all feet [s]."""
        return np.concatenate([(s.liftoff_s - s.planned_liftoff_s)[s.planned_liftoff_s <= until_s] for s in self.schedules])
