# IIT HyQ from example-robot-data (hyq_description/robots/hyq_no_sensors.urdf): an 87 kg hydraulic
# quadruped, knees bent front-backward and hind-forward, its IMU mounted upside down and facing back.
# Added after the library defaults were set and not tuned for (docs/sweep.md, "Held-out robots").
# Foot names: every robot YAML names its feet FL, FR, RL, RR (front/rear, left/right), the names
# the log uses (/feet/<name>/force) and the order of sim.foot_sensors' per-foot lists, whatever
# the URDF calls them (HyQ: lf, rf, lh, rh).
name: hyq
urdf: hyq                 # an example-robot-data name, or a path to a .urdf (relative to this file)
base_frame: base_link     # the URDF root
feet:                     # the Go1's 50/25 scaled by weight: 86.77 kg / 13.10 kg (URDF masses) ~ 6.6
  - {name: FL, frame: lf_foot, force: {threshold_on: 331.0, threshold_off: 165.5}}
  - {name: FR, frame: rf_foot, force: {threshold_on: 331.0, threshold_off: 165.5}}
  - {name: RL, frame: lh_foot, force: {threshold_on: 331.0, threshold_off: 165.5}}
  - {name: RR, frame: rh_foot, force: {threshold_on: 331.0, threshold_off: 165.5}}
joint_map: {}             # log joint name -> URDF joint name; the log uses the URDF names (lf_haa_joint, ...)
imu:
  frame: trunk_imu        # base_T_imu from the URDF: (0.29, 0, 0.0999) m, turned 180° about base y (x back, z down)
lidar:                    # on top of the trunk (not in the URDF)
  base_p_lidar: [0.0, 0.0, 0.20]    # [m]
  base_rpy_lidar: [0.0, 0.0, 0.0]   # [rad]
camera:                   # forward-looking on the front of the trunk (not in the URDF); ROS optical frame:
                          # z forward, x right, y down
  base_p_camera: [0.50, 0.0, 0.08]                                 # [m]
  base_rpy_camera: [-1.5707963267948966, 0.0, -1.5707963267948966] # [rad]: z = base x, x = -base y, y = -base z
  width: 640              # [px]
  height: 480
  K: [460.0, 0.0, 319.5, 0.0, 460.0, 239.5, 0.0, 0.0, 1.0]         # [px], pixel centres at integers (OpenCV)
  D: [-0.05, 0.02, 0.0, 0.0, 0.0]                                  # plumb_bob: k1, k2, p1, p2, k3
# Base above the feet: ~0.72 x the stretched leg (0.776 m at the neutral pose, HAA offset included)
standing_height_m: 0.56
