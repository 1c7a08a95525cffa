"""The factor library the fgquad graph is built from.

One module per factor family. Each holds a pure residual with analytic Jacobians and a
``make_*_factor(keys, measurement, noise)`` that binds it for GTSAM, using a built-in
GTSAM factor wherever one fits (a Python ``CustomFactor`` is ~10x slower to linearise):

    imu           preintegration parameters from IMU noise densities; CombinedImuFactor
    leg_kinematic a foot point seen from the pose through forward kinematics (custom)
    contact       the foothold episode: robust kinematic factor, slip link, flat-ground height (built-in)
    leg_velocity  body-frame velocity from the legs on (X, V) (custom)
    leg_odometry  the legs' velocities preintegrated between keyframes (built-in between)
    leg_velocity_track  every leg velocity of an interval on the state at its start, carried by the IMU (custom)
    pose          pose prior / between for LiDAR and AprilTag (built-ins)
    noise         covariances to GTSAM noise models, robust kernels

Conventions. The navigation state is that of the IMU frame ``i``: X = world_T_imu
(gtsam.Pose3), V = world_v_imu (world frame), B = imuBias.ConstantBias (accel, gyro; IMU
frame). Measurements made for the base are moved to the IMU frame by the caller
(``imu_T_base``), so the IMU-to-base extrinsic is exact and preintegration needs no
``body_P_sensor``. Pose3 tangent vectors are (δθ, δt), both in the body frame, the
rotation right-perturbed: R ← R Exp(δθ), t ← t + R δt (first order, GTSAM's Pose3
retraction).
"""

from factors.contact import make_contact_factor, make_foothold_prior, make_slip_factor, make_terrain_height_factor
from factors.imu import make_imu_factor, make_preintegration_params, make_zero_rate_factor
from factors.leg_odometry import make_leg_odometry_factor
from factors.leg_kinematic import foot_point_covariance, leg_kinematic_residual, make_leg_kinematic_factor
from factors.leg_velocity import leg_velocity_residual, make_leg_velocity_factor
from factors.leg_velocity_track import make_leg_velocity_track_factor
from factors.noise import gaussian, robust
from factors.pose import make_pose_between_factor, make_pose_prior_factor, pose_covariance_to_gtsam

__all__ = [
    "foot_point_covariance",
    "gaussian",
    "leg_kinematic_residual",
    "leg_velocity_residual",
    "make_contact_factor",
    "make_foothold_prior",
    "make_imu_factor",
    "make_leg_kinematic_factor",
    "make_leg_odometry_factor",
    "make_leg_velocity_factor",
    "make_leg_velocity_track_factor",
    "make_pose_between_factor",
    "make_pose_prior_factor",
    "make_preintegration_params",
    "make_slip_factor",
    "make_terrain_height_factor",
    "make_zero_rate_factor",
    "pose_covariance_to_gtsam",
    "robust",
]
