# A lab of 12 m x 8 m (wall centre lines at x = +-6 m, y = +-4 m), 3 m high with a ceiling,
# four pillars, furniture-sized boxes and a small ramp. Shared by lidar_room.yaml and
# lidar_mapping.yaml; both paths keep >= 0.7 m from every obstacle (tests/test_sim_lidar.py).
# World frame: z up, the floor at z = 0. Reflectivity in [0, 1] (intensity = 100 x reflectivity x cos incidence).
primitives:
  - {kind: floor, center_xy: [0.0, 0.0], size_xy: [12.4, 8.4], z_m: 0.0, reflectivity: 0.25}
  - {kind: ceiling, center_xy: [0.0, 0.0], size_xy: [12.4, 8.4], z_m: 3.0, reflectivity: 0.7}
  # walls (0.2 m thick, 3 m high)
  - {kind: wall, start_xy: [-6.1, -4.0], end_xy: [6.1, -4.0], height_m: 3.0, thickness_m: 0.2, reflectivity: 0.6}
  - {kind: wall, start_xy: [-6.1, 4.0], end_xy: [6.1, 4.0], height_m: 3.0, thickness_m: 0.2, reflectivity: 0.6}
  - {kind: wall, start_xy: [-6.0, -4.0], end_xy: [-6.0, 4.0], height_m: 3.0, thickness_m: 0.2, reflectivity: 0.6}
  - {kind: wall, start_xy: [6.0, -4.0], end_xy: [6.0, 4.0], height_m: 3.0, thickness_m: 0.2, reflectivity: 0.6}
  # pillars, floor to ceiling
  - {kind: cylinder, center_xy: [-3.0, 1.4], radius_m: 0.25, height_m: 3.0, reflectivity: 0.5}
  - {kind: cylinder, center_xy: [3.0, 1.4], radius_m: 0.25, height_m: 3.0, reflectivity: 0.5}
  - {kind: cylinder, center_xy: [-3.0, -1.6], radius_m: 0.25, height_m: 3.0, reflectivity: 0.5}
  - {kind: cylinder, center_xy: [3.0, -1.6], radius_m: 0.25, height_m: 3.0, reflectivity: 0.5}
  # furniture between the pillars
  - {kind: box, center: [3.0, -0.1, 0.375], size: [0.7, 1.4, 0.75], yaw_rad: 0.0, reflectivity: 0.4}     # desk
  - {kind: box, center: [-3.0, -0.1, 0.9], size: [0.5, 1.0, 1.8], yaw_rad: 0.0, reflectivity: 0.35}     # cabinet
  # in the corners, outside the mapping loop
  - {kind: box, center: [5.55, 3.55, 0.5], size: [0.6, 0.6, 1.0], yaw_rad: 0.0, reflectivity: 0.45}     # crate
  - {kind: box, center: [-5.6, 3.5, 1.0], size: [0.5, 0.8, 2.0], yaw_rad: 0.0, reflectivity: 0.3}       # shelf
  - {kind: ramp, center_xy: [5.5, -3.55], size_xy: [0.8, 0.5], rise_m: 0.25, yaw_rad: 3.141592653589793, reflectivity: 0.5}
