# Figure-of-8 (6): seed 002's hardest course (Table 3). Two lobes of radius 6.5 m centred 6 m
# either side of the crossing point; gates 0-2 go round the east lobe clockwise, gates 3-5 round the
# west lobe counter-clockwise. No gate sits at the crossing. One lap flies the crossing once, on the
# 2 -> 3 leg at 3.0 m; the closing 5 -> 0 leg (flown only with laps > 1) would cross it at 2.0 m.
# Gate 5, the finish, faces its approach from gate 4.
schema: mavrace-course/1
name: figure8
description: Seed 002's figure-of-eight, 6 gates on two lobes, no gate at the crossing.
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
start: {north_m: 0.0, east_m: 0.0, down_m: 0.0, yaw_deg: 88.9}
laps: 1
gate_defaults: {width_m: 1.5, height_m: 1.5, thickness_m: 0.1}
gates:
  - {north_m: 0.1, east_m: 5.0, down_m: -2.0, yaw_deg: 88.9}  # 0
  - {north_m: -6.4, east_m: 11.5, down_m: -2.5, yaw_deg: 180.0}  # 1
  - {north_m: -12.9, east_m: 5.0, down_m: -3.0, yaw_deg: 271.1}  # 2
  - {north_m: 0.1, east_m: -7.0, down_m: -3.0, yaw_deg: 271.1}  # 3
  - {north_m: -6.4, east_m: -13.5, down_m: -2.5, yaw_deg: 180.0}  # 4
  - {north_m: -12.9, east_m: -7.0, down_m: -2.0, yaw_deg: 135.0}  # 5
fence:
  polygon_ne_m: [[-25.0, -25.0], [-25.0, 20.0], [10.0, 20.0], [10.0, -25.0]]
  min_alt_m: 0.0
  max_alt_m: 15.0
