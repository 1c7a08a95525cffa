# ANYbotics ANYmal C from example-robot-data (anymal_c_simple_description/urdf/anymal.urdf).
# Foot names: every robot YAML names its feet FL, FR, RL, RR (front/rear, left/right), the names
# the log uses (/feet/<name>/force) and the order of sim.foot_sensors' per-foot lists, whatever
# the URDF calls them (ANYmal: LF, RF, LH, RH).
name: anymal_c
urdf: anymal_c            # an example-robot-data name, or a path to a .urdf (relative to this file)
base_frame: base          # the URDF root
feet:                     # the Go1's 50/25 scaled by weight: 52.1 kg / 13.1 kg (URDF masses) ~ 4
  - {name: FL, frame: LF_FOOT, force: {threshold_on: 200.0, threshold_off: 100.0}}
  - {name: FR, frame: RF_FOOT, force: {threshold_on: 200.0, threshold_off: 100.0}}
  - {name: RL, frame: LH_FOOT, force: {threshold_on: 200.0, threshold_off: 100.0}}
  - {name: RR, frame: RH_FOOT, force: {threshold_on: 200.0, threshold_off: 100.0}}
joint_map: {}             # log joint name -> URDF joint name; the log uses the URDF names (LF_HAA, ...)
imu:
  frame: imu_link         # base_T_imu from the URDF: (0.2488, 0.0084, 0.0463) m, turned 90° about base z
lidar:                    # the explicit poses null: merged over another robot's YAML, its explicit mount would win
  frame: lidar            # the URDF's Velodyne VLP-16 in its cage at the rear top: (-0.364, 0, 0.142) m, yaw -90°
  base_p_lidar: null
  base_rpy_lidar: null
camera:                   # the URDF's forward wide-angle camera, (0.513, 0, 0.015) m: its frame is a ROS
  frame: wide_angle_camera_front_camera_parent   # optical frame (rpy -90°, 0, -90°: z = base x, x = -base y)
  base_p_camera: null
  base_rpy_camera: null
  width: 640              # [px]
  height: 480
  K: [460.0, 0.0, 319.5, 0.0, 460.0, 239.5, 0.0, 0.0, 1.0]         # [px], pixel centres at integers (OpenCV)
  D: [-0.05, 0.02, 0.0, 0.0, 0.0]                                  # plumb_bob: k1, k2, p1, p2, k3
# Base above the foot centres: 0.70 x the stretched leg (HFE to foot centre, 0.623 m straight down in
# the neutral pose), the Go1's ratio (go1.yaml: 0.30 m over 0.426 m); the SRDF's "standing" pose gives 0.532 m.
standing_height_m: 0.44
