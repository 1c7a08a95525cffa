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


@dataclass(slots=True)
class LidarScan:
    """A LiDAR sweep arrived: emitted for the ``/points`` message, before it is processed.

    Attributes:
        stamp_s: the sweep's start (the message stamp) [s].
        end_s: the sweep's end, the scan's reference time: its registration result will be
            of the base pose at this time [s]. Lets the graph put a keyframe there.
    """

    stamp_s: float
    end_s: float


@dataclass(slots=True)
class LidarPose:
    """A scan registered against the prior map, delivered once its processing has finished in log time.

    Attributes:
        stamp_s: the scan's reference time (sweep end) [s].
        available_s: when the result became available: ``stamp_s`` + processing latency [s].
        world_T_base: (4, 4) the measured base pose in the estimators' world frame.
        covariance: (6, 6) of world_T_base in GTSAM's Pose3 tangent order [δθ, δt], right
            perturbation (world_T_base · Exp(ξ)), from the registration's Hessian.
        predicted_world_T_base: (4, 4) the estimate it was registered from (the initial guess).
        fitness, inlier_rmse_m: the registration's.
        hessian_eigenvalues: (6,) the degeneracy measure (small: a weak direction).
    """

    stamp_s: float
    available_s: float
    world_T_base: np.ndarray
    covariance: np.ndarray
    predicted_world_T_base: np.ndarray
    fitness: float
    inlier_rmse_m: float
    hessian_eigenvalues: np.ndarray


@dataclass(slots=True)
class LidarDelta:
    """LiDAR odometry between two consecutive scans (no prior map), delivered like :class:`LidarPose`.

    Attributes:
        stamp_s: this scan's reference time [s].
        previous_s: the previous scan's [s].
        available_s: when the result became available [s].
        delta: (4, 4) base(previous)_T_base(this).
        covariance: (6, 6) of delta, [δθ, δt], right perturbation.
    """

    stamp_s: float
    previous_s: float
    available_s: float
    delta: np.ndarray
    covariance: np.ndarray


@dataclass(slots=True)
class ImageArrived:
    """A camera image that the tag stage will use arrived: emitted for it, before it is processed.

    Attributes:
        stamp_s: the image's stamp, the reference time of its :class:`TagPose` [s]. Lets the
            graph put a keyframe there (as :class:`LidarScan` does at a sweep end).
    """

    stamp_s: float


@dataclass(slots=True)
class TagPose:
    """The base pose measured from the mapped AprilTags of one image, delivered like :class:`LidarPose`.

    Attributes:
        stamp_s: the image's stamp [s].
        available_s: when the result became available: ``stamp_s`` + processing latency [s].
        world_T_base: (4, 4) the measured base pose in the estimators' world frame (the tag
            map's frame moved by the stage's ``map_T_world``).
        covariance: (6, 6) of world_T_base, GTSAM's Pose3 order [δθ, δt], right perturbation,
            from the corners' reprojection Jacobian of every tag used.
        predicted_world_T_base: (4, 4) the estimate at the image's stamp (the gate's prediction).
        tag_ids: the mapped tags the pose is fitted to.
        reprojection_error_px: RMS corner reprojection error of the joint fit [px].
    """

    stamp_s: float
    available_s: float
    world_T_base: np.ndarray
    covariance: np.ndarray
    predicted_world_T_base: np.ndarray
    tag_ids: tuple[int, ...]
    reprojection_error_px: float


@dataclass(slots=True)
class TagSighting:
    """A tag that is not in the tag map, seen in one image (for landmarks), delivered like :class:`TagPose`.

    Attributes:
        stamp_s: the image's stamp [s].
        available_s: when it became available [s].
        tag_id: the tag's id.
        camera_T_tag: (4, 4) its pose in the camera (optical) frame [m].
        covariance: (6, 6) of camera_T_tag, [δθ, δt], right perturbation (tag frame).
    """

    stamp_s: float
    available_s: float
    tag_id: int
    camera_T_tag: np.ndarray
    covariance: np.ndarray


LidarResult = LidarPose | LidarDelta
TagResult = TagPose | TagSighting
FrontendSample = ImuSample | StaticInit | ImuGap | LegSample | LidarScan | ImageArrived
