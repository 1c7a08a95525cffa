"""The contact modes of the paper's Fig. 6: what the foot sensor says against where the plan is.

A mode is named "<sensor state> & <plan phase>". The sensor state is *contact* (loaded)
or *swing* (unloaded); the plan phase is the planned swing or stance, split into an
early window (the first ``edge_fraction`` of the phase), the middle, and a late window
(the last ``edge_fraction``). Reading of the six disagreeing modes:

=========================  ==========================  =========================================
mode                       sensor & plan               meaning
=========================  ==========================  =========================================
CONTACT_EARLY_SWING        loaded, early swing         late lift-off (the foot has not left yet)
CONTACT_SWING              loaded, mid swing           unexpected contact: stumble, obstacle
CONTACT_LATE_SWING         loaded, late swing          early touchdown
SWING_EARLY_CONTACT        unloaded, early stance      late touchdown (the foot has not landed yet)
SWING_CONTACT              unloaded, mid stance        lost contact: slip, hole, or a sensor fault
SWING_LATE_CONTACT         unloaded, late stance       early lift-off
=========================  ==========================  =========================================

plus the two agreeing modes STANCE (loaded, planned stance) and SWING (unloaded, planned
swing). Without a plan, or with the sensor replaced by a fallback, only STANCE and
SWING are reported.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class ContactMode(enum.Enum):
    STANCE = "stance"
    SWING = "swing"
    CONTACT_EARLY_SWING = "contact_early_swing"
    CONTACT_SWING = "contact_swing"
    CONTACT_LATE_SWING = "contact_late_swing"
    SWING_EARLY_CONTACT = "swing_early_contact"
    SWING_CONTACT = "swing_contact"
    SWING_LATE_CONTACT = "swing_late_contact"


EDGE_MODES = frozenset(
    {ContactMode.CONTACT_EARLY_SWING, ContactMode.CONTACT_LATE_SWING, ContactMode.SWING_EARLY_CONTACT, ContactMode.SWING_LATE_CONTACT}
)
"""Disagreements at a touchdown or lift-off edge: the sensor decides at once."""

MID_PHASE_MODES = frozenset({ContactMode.CONTACT_SWING, ContactMode.SWING_CONTACT})
"""Disagreements in the middle of a phase: the sensor decides only after they persist."""

# Confidence in the reported contact, by how it was decided.
CONFIDENCE_AGREE = 1.0
CONFIDENCE_EDGE = 0.7
CONFIDENCE_MID_PHASE = 0.3
CONFIDENCE_PLAN_ONLY = 0.6
CONFIDENCE_KINEMATICS = 0.5
CONFIDENCE_UNAVAILABLE = 0.1


@dataclass(slots=True)
class FootContact:
    """Contact of one foot, as the estimators use it.

    Attributes:
        foot: foot name.
        in_contact: whether the estimators should treat the foot as a fixed contact.
        mode: the sensor-versus-plan mode (see the module docstring).
        confidence: trust in ``in_contact``, in [0, 1].
        source: what decided it: ``sensor+plan``, ``sensor``, ``plan`` or ``kinematics``.
    """

    foot: str
    in_contact: bool
    mode: ContactMode
    confidence: float
    source: str


def classify(sensor_contact: bool, plan_stance: bool, phase: float, edge_fraction: float) -> ContactMode:
    """The Fig. 6 mode of one foot.

    Args:
        sensor_contact: the sensor reads loaded.
        plan_stance: the plan is in stance (else in swing).
        phase: progress within the planned stance or swing, in [0, 1).
        edge_fraction: size of the early and the late window, as a fraction of the phase.
    """
    if sensor_contact == plan_stance:
        return ContactMode.STANCE if plan_stance else ContactMode.SWING
    early = phase < edge_fraction
    late = phase >= 1.0 - edge_fraction
    if sensor_contact:  # loaded during a planned swing
        if early:
            return ContactMode.CONTACT_EARLY_SWING
        return ContactMode.CONTACT_LATE_SWING if late else ContactMode.CONTACT_SWING
    if early:  # unloaded during a planned stance
        return ContactMode.SWING_EARLY_CONTACT
    return ContactMode.SWING_LATE_CONTACT if late else ContactMode.SWING_CONTACT
