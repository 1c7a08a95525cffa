# Unitree A1 from example-robot-data (a1_description/urdf/a1.urdf).
# Foot names: every robot YAML names its feet FL, FR, RL, RR (front/rear, left/right), the names
# the log uses (/feet/<name>/force) and the order of sim.foot_sensors' per-foot lists, whatever
# the URDF calls them.
name: a1
urdf: a1                  # an example-robot-data name, or a path to a .urdf (relative to this file)
base_frame: base          # the URDF root; trunk is fixed to it at the origin
feet:                     # thresholds as the Go1's: the A1 weighs about the same (URDF 13.7 kg vs 13.1 kg)
  - {name: FL, frame: FL_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
  - {name: FR, frame: FR_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
  - {name: RL, frame: RL_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
  - {name: RR, frame: RR_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
joint_map: {}             # log joint name -> URDF joint name; the log uses the URDF names
imu:
  frame: imu_link         # base_T_imu from the URDF: at the base origin, identity rotation
lidar:                    # a Velodyne VLP-16 on the trunk's back (not in the URDF); trunk box 0.267 x 0.194 x 0.114 m
  base_p_lidar: [0.0, 0.0, 0.12]    # [m]
  base_rpy_lidar: [0.0, 0.0, 0.0]   # [rad]
camera:                   # forward-looking on the front of the trunk (not in the URDF); ROS optical frame:
                          # z forward, x right, y down
  base_p_camera: [0.15, 0.0, 0.03]                                 # [m]
  base_rpy_camera: [-1.5707963267948966, 0.0, -1.5707963267948966] # [rad]: z = base x, x = -base y, y = -base z
  width: 640              # [px]
  height: 480
  K: [460.0, 0.0, 319.5, 0.0, 460.0, 239.5, 0.0, 0.0, 1.0]         # [px], pixel centres at integers (OpenCV)
  D: [-0.05, 0.02, 0.0, 0.0, 0.0]                                  # plumb_bob: k1, k2, p1, p2, k3
# Base above the foot centres: 0.70 x the stretched leg (hip to foot centre, 0.2 + 0.2 m = 0.400 m),
# the Go1's ratio (go1.yaml: 0.30 m over 0.426 m); the SRDF's "standing" pose gives 0.246 m.
standing_height_m: 0.28
