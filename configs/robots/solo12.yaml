# ODRI Solo12 from example-robot-data (solo_description/robots/solo12.urdf).
# Foot names: every robot YAML names its feet FL, FR, RL, RR (front/rear, left/right), the names
# the log uses (/feet/<name>/force) and the order of sim.foot_sensors' per-foot lists, whatever
# the URDF calls them (Solo: FL, FR, HL, HR). Its feet have no collision sphere: point feet.
name: solo12
urdf: solo12              # an example-robot-data name, or a path to a .urdf (relative to this file)
base_frame: base_link     # the URDF root
feet:                     # the Go1's 50/25 scaled by weight: 2.50 kg / 13.1 kg (URDF masses) ~ 0.19
  - {name: FL, frame: FL_FOOT, force: {threshold_on: 9.5, threshold_off: 4.75}}
  - {name: FR, frame: FR_FOOT, force: {threshold_on: 9.5, threshold_off: 4.75}}
  - {name: RL, frame: HL_FOOT, force: {threshold_on: 9.5, threshold_off: 4.75}}
  - {name: RR, frame: HR_FOOT, force: {threshold_on: 9.5, threshold_off: 4.75}}
joint_map: {}             # log joint name -> URDF joint name; the log uses the URDF names (FL_HAA, ...)
imu:                      # not in the URDF: the Solo12's IMU (a VectorNav VN-100) sits in the middle of the
  frame: null             # body's electronics bay; taken at the base origin, axes along the base's
  base_p_imu: [0.0, 0.0, 0.0]   # [m]
  base_rpy_imu: [0.0, 0.0, 0.0] # [rad]
lidar:                    # a small LiDAR on top of the body (not in the URDF; the body is ~5 cm thick)
  base_p_lidar: [0.0, 0.0, 0.08]    # [m]
  base_rpy_lidar: [0.0, 0.0, 0.0]   # [rad]
camera:                   # forward-looking at the front of the body (not in the URDF); ROS optical frame:
                          # z forward, x right, y down
  base_p_camera: [0.2, 0.0, 0.02]                                  # [m]
  base_rpy_camera: [-1.5707963267948966, 0.0, -1.5707963267948966] # [rad]: z = base x, x = -base y, y = -base z
  width: 640              # [px]
  height: 480
  K: [460.0, 0.0, 319.5, 0.0, 460.0, 239.5, 0.0, 0.0, 1.0]         # [px], pixel centres at integers (OpenCV)
  D: [-0.05, 0.02, 0.0, 0.0, 0.0]                                  # plumb_bob: k1, k2, p1, p2, k3
# Base above the feet: 0.70 x the stretched leg (HFE to foot, 0.16 + 0.16 m = 0.320 m), the Go1's
# ratio (go1.yaml: 0.30 m over 0.426 m); the SRDF's "standing" pose gives 0.216 m.
standing_height_m: 0.22
