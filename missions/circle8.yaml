# Circle (8): the baseline course of seed 002 (Table 1, Table 3), scaled for a 5-inch quad.
# 8 gates evenly spaced on a circle of radius 15 m (about 11.5 m between gates), centres 2.5 m
# above ground, flown clockwise seen from above. Gate yaw = direction of flight (tangent).
schema: mavrace-course/1
name: circle8
description: Seed 002's baseline circle, 8 gates on a 15 m radius, right turns, one lap.
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
start: {north_m: 0.0, east_m: 0.0, down_m: 0.0, yaw_deg: 270.0}
laps: 1
gate_defaults: {width_m: 1.5, height_m: 1.5, thickness_m: 0.1}
gates:
  - {north_m: 0.0, east_m: -5.0, down_m: -2.5, yaw_deg: 270.0}  # 0
  - {north_m: 4.39, east_m: -15.61, down_m: -2.5, yaw_deg: 315.0}  # 1
  - {north_m: 15.0, east_m: -20.0, down_m: -2.5, yaw_deg: 0.0}  # 2
  - {north_m: 25.61, east_m: -15.61, down_m: -2.5, yaw_deg: 45.0}  # 3
  - {north_m: 30.0, east_m: -5.0, down_m: -2.5, yaw_deg: 90.0}  # 4
  - {north_m: 25.61, east_m: 5.61, down_m: -2.5, yaw_deg: 135.0}  # 5
  - {north_m: 15.0, east_m: 10.0, down_m: -2.5, yaw_deg: 180.0}  # 6
  - {north_m: 4.39, east_m: 5.61, down_m: -2.5, yaw_deg: 225.0}  # 7
fence:
  polygon_ne_m: [[-10.0, -30.0], [-10.0, 20.0], [40.0, 20.0], [40.0, -30.0]]
  min_alt_m: 0.0
  max_alt_m: 15.0
