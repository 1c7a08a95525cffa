"""Per-foot contact from a force/pressure reading with a hysteresis threshold.

A foot goes into contact when its reading reaches ``threshold_on`` and out of contact
when it drops to ``threshold_off`` or below (``threshold_off <= threshold_on``); in
between it keeps its state. Thresholds are per foot and in the sensor's raw units
(the robot config holds them). Every foot starts out of contact. Non-finite readings
are ignored and counted.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fgquad.config import FootConfig


class ThresholdContactDetector:
    """Hysteresis contact detector for any number of feet, mapped by name.

    Args:
        foot_names: names of the feet, as the measurements call them.
        thresholds_on: per-foot reading at or above which a foot is in contact.
        thresholds_off: per-foot reading at or below which a foot leaves contact.
    """

    def __init__(self, foot_names: Sequence[str], thresholds_on: Sequence[float], thresholds_off: Sequence[float]) -> None:
        if not (len(foot_names) == len(thresholds_on) == len(thresholds_off)):
            raise ValueError("one on and one off threshold per foot")
        self.foot_names = tuple(foot_names)
        self._index = {name: i for i, name in enumerate(self.foot_names)}
        self.on = np.asarray(thresholds_on, float)
        self.off = np.asarray(thresholds_off, float)
        if np.any(self.off > self.on):
            raise ValueError("threshold_off must not exceed threshold_on")
        self.in_contact = np.zeros(len(self.foot_names), bool)
        self.last_value = np.full(len(self.foot_names), np.nan)
        self.rejected_nonfinite = 0
        self.unknown_feet = 0
        self.touchdowns = 0
        self.liftoffs = 0

    def index(self, foot: str) -> int | None:
        """Position of ``foot`` in :attr:`foot_names`, or None."""
        return self._index.get(foot)

    def update(self, foot: str, value: float) -> bool:
        """Feed one reading; return True if the foot's contact state changed."""
        i = self._index.get(foot)
        if i is None:
            self.unknown_feet += 1
            return False
        if not np.isfinite(value):
            self.rejected_nonfinite += 1
            return False
        self.last_value[i] = value
        if self.in_contact[i]:
            if value <= self.off[i]:
                self.in_contact[i] = False
                self.liftoffs += 1
                return True
        elif value >= self.on[i]:
            self.in_contact[i] = True
            self.touchdowns += 1
            return True
        return False

    def contacts(self) -> dict[str, bool]:
        """Foot name -> in contact."""
        return {name: bool(c) for name, c in zip(self.foot_names, self.in_contact)}

    def summary(self) -> dict[str, int]:
        return {
            "touchdowns": self.touchdowns,
            "liftoffs": self.liftoffs,
            "rejected_nonfinite_force": self.rejected_nonfinite,
            "unknown_feet": self.unknown_feet,
        }


def make_contact_detector(feet: Sequence[FootConfig]) -> ThresholdContactDetector:
    """Build the detector from the robot config's feet and their force thresholds."""
    return ThresholdContactDetector(
        [f.name for f in feet], [f.force.threshold_on for f in feet], [f.force.threshold_off for f in feet]
    )
