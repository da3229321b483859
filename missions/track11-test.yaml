# Seed 004's test environment: the field, gate count and spacing of track11-train, but the gates
# stand elsewhere, on a waisted loop with two left-hand kinks among the right-hand bends, and their
# centres vary between 2.0 m and 3.0 m above ground. Inner opening 2 m x 2 m, 0.15 m deep bars.
# The start sits in the gap between gate 10 (the finish) and gate 0.
schema: mavrace-course/1
name: track11-test
description: Seed 004's test field, the same 11 gates about 5 m apart on a different, waisted loop.
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
start: {north_m: 0.0, east_m: 0.0, down_m: 0.0, yaw_deg: 161.0}
laps: 1
gate_defaults: {width_m: 2.0, height_m: 2.0, thickness_m: 0.15}
gates:
  - {north_m: -4.73, east_m: 1.63, down_m: -2.5, yaw_deg: 173.0}  # 0
  - {north_m: -9.69, east_m: 1.19, down_m: -2.8, yaw_deg: 172.8}  # 1
  - {north_m: -14.38, east_m: 2.86, down_m: -3.0, yaw_deg: 176.4}  # 2
  - {north_m: -19.14, east_m: 1.81, down_m: -3.0, yaw_deg: 214.0}  # 3
  - {north_m: -21.92, east_m: -2.23, down_m: -2.9, yaw_deg: 254.3}  # 4
  - {north_m: -21.65, east_m: -7.14, down_m: -2.6, yaw_deg: 292.3}  # 5
  - {north_m: -18.41, east_m: -10.8, down_m: -2.4, yaw_deg: 333.3}  # 6
  - {north_m: -13.54, east_m: -11.22, down_m: -2.1, yaw_deg: 6.2}  # 7
  - {north_m: -8.83, east_m: -9.74, down_m: -2.0, yaw_deg: 6.6}  # 8
  - {north_m: -3.87, east_m: -10.11, down_m: -2.0, yaw_deg: 10.6}  # 9
  - {north_m: 0.56, east_m: -8.0, down_m: -2.2, yaw_deg: 25.5}  # 10
fence:
  polygon_ne_m: [[-61.0, -54.0], [-61.0, 46.0], [39.0, 46.0], [39.0, -54.0]]
  min_alt_m: 0.0
  max_alt_m: 20.0
