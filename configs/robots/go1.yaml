# Unitree Go1 from example-robot-data (go1_description/urdf/go1.urdf).
name: go1
urdf: go1                 # an example-robot-data name, or a path to a .urdf (relative to this file)
base_frame: base          # the URDF root; trunk is fixed to it at the origin
feet:                     # name = what the log calls the foot (topic /feet/<name>/force); frame = URDF frame
  - {name: FL, frame: FL_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
  - {name: FR, frame: FR_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
  - {name: RL, frame: RL_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
  - {name: RR, frame: RR_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
joint_map: {}             # log joint name -> URDF joint name; the Go1 log uses the URDF names
imu:
  frame: imu_link         # base_T_imu from the URDF: (-0.01592, -0.06659, -0.00617) m, identity rotation
lidar:                    # a Velodyne VLP-16 on the trunk's back (not in the URDF)
  base_p_lidar: [0.05, 0.0, 0.12]   # [m]
  base_rpy_lidar: [0.0, 0.0, 0.0]   # [rad]
camera:                   # forward-looking on the front of the trunk (not the URDF's camera_optical_face,
                          # which is turned upside down); ROS optical frame: z forward, x right, y down
  base_p_camera: [0.28, 0.0, 0.05]                                 # [m]
  base_rpy_camera: [-1.5707963267948966, 0.0, -1.5707963267948966] # [rad]: z = base x, x = -base y, y = -base z
  width: 640              # [px]
  height: 480
  K: [460.0, 0.0, 319.5, 0.0, 460.0, 239.5, 0.0, 0.0, 1.0]         # [px], pixel centres at integers (OpenCV)
  D: [-0.05, 0.02, 0.0, 0.0, 0.0]                                  # plumb_bob: k1, k2, p1, p2, k3
standing_height_m: 0.30
