# S (5): seed 002's moderately complex course (Table 2, Table 3), with both left and right turns.
# The gates lie on two half-circles of radius 8 m joined at gate 2: right-hand bend through gates
# 0-2, left-hand bend through gates 2-4 (about 11.3 m between gates). Centres rise from 2.0 m to
# 3.0 m at gate 2 and back. Open course, one lap.
schema: mavrace-course/1
name: s5
description: Seed 002's S-course, 5 gates with a right-hand U-bend then a left-hand one.
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
start: {north_m: 0.0, east_m: 0.0, down_m: 0.0, yaw_deg: 0.0}
laps: 1
gate_defaults: {width_m: 1.5, height_m: 1.5, thickness_m: 0.1}
gates:
  - {north_m: 5.0, east_m: 0.0, down_m: -2.0, yaw_deg: 22.5}  # 0
  - {north_m: 13.0, east_m: 8.0, down_m: -2.5, yaw_deg: 90.0}  # 1
  - {north_m: 5.0, east_m: 16.0, down_m: -3.0, yaw_deg: 135.0}  # 2
  - {north_m: -3.0, east_m: 24.0, down_m: -2.5, yaw_deg: 90.0}  # 3
  - {north_m: 5.0, east_m: 32.0, down_m: -2.0, yaw_deg: 45.0}  # 4
fence:
  polygon_ne_m: [[-15.0, -10.0], [-15.0, 40.0], [25.0, 40.0], [25.0, -10.0]]
  min_alt_m: 0.0
  max_alt_m: 15.0
