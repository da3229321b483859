# Seed 004's training environment: 11 square gates about 5 m apart around an oval (two 11 m
# straights, two 6 m-radius bends), flown clockwise seen from above, in a 100 m x 100 m field whose
# edge is the fence. Inner opening 2 m x 2 m, 0.15 m deep bars; centres 2.5 m above ground.
# The start sits in the 10 m gap between gate 10 (the finish) and gate 0.
schema: mavrace-course/1
name: track11-train
description: Seed 004's training field, 11 gates about 5 m apart on an oval, fenced 100 x 100 m.
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
start: {north_m: 0.0, east_m: 0.0, down_m: 0.0, yaw_deg: 0.0}
laps: 1
gate_defaults: {width_m: 2.0, height_m: 2.0, thickness_m: 0.15}
gates:
  - {north_m: 5.0, east_m: 0.0, down_m: -2.5, yaw_deg: 0.5}  # 0
  - {north_m: 10.0, east_m: 0.08, down_m: -2.5, yaw_deg: 17.2}  # 1
  - {north_m: 14.05, east_m: 2.76, down_m: -2.5, yaw_deg: 57.3}  # 2
  - {north_m: 14.79, east_m: 7.56, down_m: -2.5, yaw_deg: 105.0}  # 3
  - {north_m: 11.74, east_m: 11.34, down_m: -2.5, yaw_deg: 150.6}  # 4
  - {north_m: 6.85, east_m: 12.0, down_m: -2.5, yaw_deg: 176.1}  # 5
  - {north_m: 1.85, east_m: 12.0, down_m: -2.5, yaw_deg: 180.6}  # 6
  - {north_m: -3.14, east_m: 11.89, down_m: -2.5, yaw_deg: 198.1}  # 7
  - {north_m: -7.13, east_m: 9.11, down_m: -2.5, yaw_deg: 238.7}  # 8
  - {north_m: -7.75, east_m: 4.3, down_m: -2.5, yaw_deg: 286.5}  # 9
  - {north_m: -4.61, east_m: 0.6, down_m: -2.5, yaw_deg: 333.4}  # 10
fence:
  polygon_ne_m: [[-46.0, -44.0], [-46.0, 56.0], [54.0, 56.0], [54.0, -44.0]]
  min_alt_m: 0.0
  max_alt_m: 20.0
