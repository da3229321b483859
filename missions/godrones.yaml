# Game-of-Drones-style track (seeds 000 and 001, tiers 2 and 3): 12 gates, 10-15 m apart, that
# climb from 2.5 m to 5.5 m on a right-hand sweep, come back down to 2 m, then climb again
# through a left-hand hook to the finish.
# Gates differ in size: gate 3 is wide, gate 6 small, gate 9 large, gate 11 tall.
# gate_map_noise perturbs the gate map handed to the flyer (not the world the referee judges):
# each gate centre is moved by random noise of std-dev position_std_m and its yaw by yaw_std_deg.
schema: mavrace-course/1
name: godrones
description: Game-of-Drones-style track, 12 gates of mixed sizes at 2-5.5 m, noisy gate map for the flyer.
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
start: {north_m: 0.0, east_m: 0.0, down_m: 0.0, yaw_deg: 0.0}
laps: 1
gate_defaults: {width_m: 1.6, height_m: 1.6, thickness_m: 0.15}
gates:
  - {north_m: 5.0, east_m: 0.0, down_m: -2.5, yaw_deg: 4.7}  # 0
  - {north_m: 17.0, east_m: 2.0, down_m: -3.0, yaw_deg: 19.0}  # 1
  - {north_m: 28.0, east_m: 8.0, down_m: -4.0, yaw_deg: 41.8}  # 2
  - {north_m: 35.0, east_m: 18.0, down_m: -5.0, yaw_deg: 70.3, width_m: 2.4}  # 3
  - {north_m: 36.0, east_m: 31.0, down_m: -5.5, yaw_deg: 105.3}  # 4
  - {north_m: 29.0, east_m: 41.0, down_m: -5.0, yaw_deg: 145.5}  # 5
  - {north_m: 17.0, east_m: 44.0, down_m: -4.0, yaw_deg: 185.2, width_m: 1.2, height_m: 1.2}  # 6
  - {north_m: 6.0, east_m: 39.0, down_m: -3.0, yaw_deg: 232.5}  # 7
  - {north_m: 4.0, east_m: 27.0, down_m: -2.5, yaw_deg: 231.6}  # 8
  - {north_m: -8.0, east_m: 22.0, down_m: -2.0, yaw_deg: 175.8, width_m: 2.2, height_m: 2.2}  # 9
  - {north_m: -18.0, east_m: 28.0, down_m: -3.5, yaw_deg: 136.4}  # 10
  - {north_m: -26.0, east_m: 40.0, down_m: -4.5, yaw_deg: 123.7, height_m: 2.4}  # 11
fence:
  polygon_ne_m: [[-35.0, -10.0], [-35.0, 55.0], [45.0, 55.0], [45.0, -10.0]]
  min_alt_m: 0.0
  max_alt_m: 15.0
gate_map_noise: {position_std_m: 1.0, yaw_std_deg: 10.0, seed: 2019}
