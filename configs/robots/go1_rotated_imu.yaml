# The Go1 of go1.yaml with its IMU mounted rotated: 90° about the base z, then 180° about
# the new x (base_R_imu = Rz(90°) Rx(180°): IMU x along base y, IMU y along base x, IMU z
# down), at the Go1's imu_link position. A test bed for the estimators' use of base_R_imu
# (tests/test_rotated_imu.py); no real robot is mounted like this.
name: go1_rotated_imu
urdf: go1
base_frame: base
feet:
  - {name: FL, frame: FL_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
  - {name: FR, frame: FR_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
  - {name: RL, frame: RL_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
  - {name: RR, frame: RR_foot, force: {threshold_on: 50.0, threshold_off: 25.0}}
joint_map: {}
imu:
  frame: imu_link
  base_p_imu: [-0.01592, -0.06659, -0.00617]   # the URDF's imu_link origin [m]
  base_rpy_imu: [3.141592653589793, 0.0, 1.5707963267948966]   # roll π, yaw π/2 (R = Rz(yaw) Ry(pitch) Rx(roll))
standing_height_m: 0.30
