# Circle (4): the simplest course of seed 002 (Table 3, and the unseen course of Table 4).
# 4 gates on a circle of radius 8.5 m (12 m between gates), centres 2.5 m above ground, flown
# clockwise seen from above; every turn is 90 deg. Two laps, so the last -> first leg is flown too.
schema: mavrace-course/1
name: circle4
description: Seed 002's 4-gate circle, 8.5 m radius, 90 deg right turns, two laps.
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
start: {north_m: 0.0, east_m: 0.0, down_m: 0.0, yaw_deg: 270.0}
laps: 2
gate_defaults: {width_m: 1.5, height_m: 1.5, thickness_m: 0.1}
gates:
  - {north_m: 0.0, east_m: -5.0, down_m: -2.5, yaw_deg: 270.0}  # 0
  - {north_m: 8.5, east_m: -13.5, down_m: -2.5, yaw_deg: 0.0}  # 1
  - {north_m: 17.0, east_m: -5.0, down_m: -2.5, yaw_deg: 90.0}  # 2
  - {north_m: 8.5, east_m: 3.5, down_m: -2.5, yaw_deg: 180.0}  # 3
fence:
  polygon_ne_m: [[-10.0, -25.0], [-10.0, 15.0], [25.0, 15.0], [25.0, -25.0]]
  min_alt_m: 0.0
  max_alt_m: 15.0
