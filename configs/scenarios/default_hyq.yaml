# default.yaml with a HyQ (held out: not tuned for): the robot trotting two laps of a 3 m square at 0.5 m/s.
# The corners are widened to 0.6 m: at default.yaml's 0.3 m the simulator's IK drives a hind HFE onto its
# -1.22 rad limit in a corner (t = 34 s).
# It stands still for 2 s, walks (~47 s incl. the smooth start and stop), finishes its
# last steps and stands still again for ~5 s at the end, back where it started.
robot_file: ../robots/hyq.yaml
sim:
  duration_s: 55.0
  standing_s: 2.0
  seed: 0
  path:
    kind: square
    size_m: 3.0             # distance between opposite sides
    speed_mps: 0.5
    yaw_rate_radps: 0.5     # used by turn_in_place only
    laps: 2.0
    corner_radius_m: 0.6    # peak corner curvature 1/r, eased in and out
  gait:                     # trot, as in the paper
    swing_s: 0.3
    stance_s: 0.3
    step_height_m: 0.08
  rates:                    # paper: IMU 400 Hz, encoders and foot sensors 100 Hz; mocap 100 Hz
    imu_hz: 400.0
    joints_hz: 100.0
    feet_hz: 100.0
    gait_plan_hz: 100.0
    ground_truth_hz: 100.0
  imu:
    gyro_noise: 1.0e-3      # [rad/s/sqrt(Hz)]
    accel_noise: 1.0e-2     # [m/s^2/sqrt(Hz)]
    gyro_bias_rw: 1.0e-5    # [rad/s^2/sqrt(Hz)]
    accel_bias_rw: 1.0e-4   # [m/s^3/sqrt(Hz)]
    gyro_bias0: [0.002, -0.001, 0.0015]
    accel_bias0: [0.02, -0.015, 0.01]
  encoders:
    noise_rad: 1.0e-3
    resolution_rad: 3.834951969714103e-4   # 2 pi / 2^14
  foot_sensors:             # default.yaml's Go1 sensors scaled by weight (86.77 kg / 13.10 kg ~ 6.6), as the robot's thresholds
    offsets: [33.1, -19.9, 53.0, 0.0]
    gains: [1.0, 0.35, 0.8, 1.2]
    full_scale: 3974.0
    noise: 53.0
    touchdown_jitter_s: 0.02   # std of the true touchdown vs the plan (early < 0 < late)
    liftoff_jitter_s: 0.02
  slips: []
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
