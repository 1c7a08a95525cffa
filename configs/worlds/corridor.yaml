# A plain corridor 2 m wide (wall faces at y = +-1 m) and 3 m high with a ceiling, walls from
# x = -1 m to x = 31 m, open at both ends: along x nothing but the ends of the walls, floor and
# ceiling is seen (the LiDAR's degenerate direction).
primitives:
  - {kind: floor, center_xy: [15.0, 0.0], size_xy: [32.0, 2.4], z_m: 0.0, reflectivity: 0.25}
  - {kind: ceiling, center_xy: [15.0, 0.0], size_xy: [32.0, 2.4], z_m: 3.0, reflectivity: 0.7}
  - {kind: wall, start_xy: [-1.0, -1.1], end_xy: [31.0, -1.1], height_m: 3.0, thickness_m: 0.2, reflectivity: 0.6}
  - {kind: wall, start_xy: [-1.0, 1.1], end_xy: [31.0, 1.1], height_m: 3.0, thickness_m: 0.2, reflectivity: 0.6}
