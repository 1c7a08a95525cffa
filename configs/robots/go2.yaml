# Unitree Go2 from example-robot-data (go2_description/urdf/go2.urdf). Added after the library defaults
# were set and not tuned for: the held-out robot of the sweep's Go1 family (docs/sweep.md, "Held-out robots").
# Foot names: every robot YAML names its feet FL, FR, RL, RR (front/rear, left/right), the names
# the log uses (/feet/<name>/force) and the order of sim.foot_sensors' per-foot lists.
name: go2
urdf: go2                 # an example-robot-data name, or a path to a .urdf (relative to this file)
base_frame: base          # the URDF root
feet:                     # the Go1's 50/25 scaled by weight: 16.09 kg / 13.10 kg (URDF masses) ~ 1.23
  - {name: FL, frame: FL_foot, force: {threshold_on: 61.0, threshold_off: 30.5}}
  - {name: FR, frame: FR_foot, force: {threshold_on: 61.0, threshold_off: 30.5}}
  - {name: RL, frame: RL_foot, force: {threshold_on: 61.0, threshold_off: 30.5}}
  - {name: RR, frame: RR_foot, force: {threshold_on: 61.0, threshold_off: 30.5}}
joint_map: {}             # log joint name -> URDF joint name; the log uses the URDF names
imu:
  frame: imu              # base_T_imu from the URDF: (-0.02557, 0, 0.04232) m, identity rotation
lidar:                    # on the trunk's back (not in the URDF; the real Go2's L1 sits at the head)
  base_p_lidar: [0.0, 0.0, 0.12]    # [m]
  base_rpy_lidar: [0.0, 0.0, 0.0]   # [rad]
camera:                   # forward-looking on the front of the trunk (not in the URDF); ROS optical frame:
                          # z forward, x right, y down
  base_p_camera: [0.30, 0.0, 0.05]                                 # [m]
  base_rpy_camera: [-1.5707963267948966, 0.0, -1.5707963267948966] # [rad]: z = base x, x = -base y, y = -base z
  width: 640              # [px]
  height: 480
  K: [460.0, 0.0, 319.5, 0.0, 460.0, 239.5, 0.0, 0.0, 1.0]         # [px], pixel centres at integers (OpenCV)
  D: [-0.05, 0.02, 0.0, 0.0, 0.0]                                  # plumb_bob: k1, k2, p1, p2, k3
# Base above the feet: 0.70 x the stretched leg (0.426 m, the Go1's), the Go1's ratio (go1.yaml: 0.30 m)
standing_height_m: 0.30
