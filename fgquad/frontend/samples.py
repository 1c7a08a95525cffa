"""The front end's typed samples: what it hands every estimator that consumes it.

The front end turns each raw measurement into at most one of these (an IMU sample passes
through unchanged once the start is found). Stamps are seconds on the log's clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgquad.frontend.contact_modes import FootContact
from fgquad.frontend.leg_velocity import KinematicSample, LegVelocity
from fgquad.frontend.static_init import InitialState
from fgquad.measurements import ImuSample


@dataclass(slots=True)
class StaticInit:
    """The static initialisation is done: emitted instead of the IMU sample that completed it.

    Attributes:
        stamp_s: the IMU sample's stamp [s].
        initial: attitude, gyro bias and the window it came from.
        imu: the IMU sample that completed it (the start of the estimators' IMU stream).
        base_p_feet: (F, 3) foot points in the base frame at the latest joint sample, or None.
    """

    stamp_s: float
    initial: InitialState
    imu: ImuSample
    base_p_feet: np.ndarray | None


@dataclass(slots=True)
class ImuGap:
    """The IMU stream stopped for longer than the front end bridges; emitted instead of the
    first IMU sample after the gap.

    Attributes:
        stamp_s: the first sample after the gap [s].
        gap_s: time since the previous accepted sample [s].
        imu: that sample (the estimators restart their IMU intervals from it).
    """

    stamp_s: float
    gap_s: float
    imu: ImuSample


@dataclass(slots=True)
class LegSample:
    """The front end's result of one joint sample.

    Attributes:
        stamp_s: the joint sample's stamp [s].
        contacts: foot -> contact state (in contact, mode, confidence, source) at the stamp.
        velocity: base velocity from the stance legs (base frame) with covariance, or None
            when no foot qualified.
        kinematics: the kinematic sample the position algorithms and the graph read (it
            may refer to an earlier joint sample: the lift-off guard), or None.
        base_p_feet: (F, 3) world-fixed foot points in the base frame at this sample [m].
        base_omega: the bias-corrected base angular rate used [rad/s], base frame.
        standstill: every foot in the velocity, its speed at most the standstill speed,
            and no joint moved over the still window.
        bridge: while the IMU has stalled, the virtual IMU sample at this stamp that the legs
            made (their base rotation rate, no acceleration): estimators integrate it before
            this sample, with their covariance inflated for it; None normally.
    """

    stamp_s: float
    contacts: dict[str, FootContact]
    velocity: LegVelocity | None
    kinematics: KinematicSample | None
    base_p_feet: np.ndarray
    base_omega: np.ndarray
    standstill: bool
    bridge: ImuSample | None = None

    def stance(self) -> dict[str, bool]:
        return {foot: c.in_contact for foot, c in self.contacts.items()}


FrontendSample = ImuSample | StaticInit | ImuGap | LegSample
