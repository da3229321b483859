# Seed 003's suburb: a learner drone at a fixed 3 m altitude must reach a goal 50 m away through
# a neighbourhood of houses, trees, a parked car and a lamp post, inside a geofence whose ceiling
# (6 m) is below every roof, so the houses have to be flown around, not over. No gates.
#
# Layout (north up): the start is on the south street, the goal on the north street, and the
# central block of three houses stands between them; the west and east streets join the two.
# Roads are 6 m wide: south N -3..3, north N 47..53, west E -14..-8, east E 8..14.
#
# Random drones wander the west and east streets at the flight altitude. count selects seed 003's
# scenarios: 0 = learner alone, 1 = with random drone 1 (east street), 2 = with drones 1 and 2.
# Course.with_drones(n) and the SITL's `--drones N` override the count given here.
schema: mavrace-course/1
name: neighborhood
description: Seed 003's suburb, fly 50 m at 3 m round houses and trees to a goal, 0-2 random drones.
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
start: {north_m: 0.0, east_m: 0.0, down_m: 0.0, yaw_deg: 0.0}
laps: 1
gates: []
goal: {north_m: 50.0, east_m: 0.0, down_m: -3.0, radius_m: 2.0}
obstacles:
  # Central block, between start and goal.
  - {type: box, name: house-c1, center_ned_m: [10.0, 0.0, -3.5], size_m: [9.0, 10.0, 7.0]}
  - {type: box, name: house-c2, center_ned_m: [25.0, 0.0, -3.75], size_m: [9.0, 10.0, 7.5]}
  - {type: box, name: house-c3, center_ned_m: [40.0, 0.0, -3.5], size_m: [9.0, 10.0, 7.0]}
  # West block.
  - {type: box, name: house-w1, center_ned_m: [10.0, -23.0, -3.25], size_m: [10.0, 12.0, 6.5]}
  - {type: box, name: house-w2, center_ned_m: [26.0, -22.0, -4.0], size_m: [12.0, 10.0, 8.0]}
  - {type: box, name: house-w3, center_ned_m: [41.0, -23.0, -3.25], size_m: [9.0, 12.0, 6.5]}
  # East block; e2 stands at an angle to the street.
  - {type: box, name: house-e1, center_ned_m: [10.0, 23.0, -3.75], size_m: [10.0, 11.0, 7.5]}
  - {type: box, name: house-e2, center_ned_m: [25.0, 24.0, -3.5], size_m: [9.0, 11.0, 7.0], yaw_deg: 15.0}
  - {type: box, name: house-e3, center_ned_m: [40.0, 23.0, -4.0], size_m: [10.0, 11.0, 8.0]}
  # Trees: a trunk (cylinder) under a crown (sphere, 3.2-6.8 m above ground).
  - {type: cylinder, name: tree-1-trunk, center_ned_m: [17.5, -3.0, -2.0], radius_m: 0.25, height_m: 4.0}
  - {type: sphere, name: tree-1-crown, center_ned_m: [17.5, -3.0, -5.0], radius_m: 1.8}
  - {type: cylinder, name: tree-2-trunk, center_ned_m: [32.5, 3.0, -2.0], radius_m: 0.25, height_m: 4.0}
  - {type: sphere, name: tree-2-crown, center_ned_m: [32.5, 3.0, -5.0], radius_m: 1.8}
  - {type: cylinder, name: tree-3-trunk, center_ned_m: [17.0, 16.5, -2.0], radius_m: 0.25, height_m: 4.0}
  - {type: sphere, name: tree-3-crown, center_ned_m: [17.0, 16.5, -5.0], radius_m: 1.8}
  - {type: cylinder, name: tree-4-trunk, center_ned_m: [33.0, -16.5, -2.0], radius_m: 0.25, height_m: 4.0}
  - {type: sphere, name: tree-4-crown, center_ned_m: [33.0, -16.5, -5.0], radius_m: 1.8}
  - {type: cylinder, name: tree-5-trunk, center_ned_m: [57.0, -20.0, -2.0], radius_m: 0.25, height_m: 4.0}
  - {type: sphere, name: tree-5-crown, center_ned_m: [57.0, -20.0, -5.0], radius_m: 1.8}
  - {type: cylinder, name: tree-6-trunk, center_ned_m: [57.0, 6.0, -2.0], radius_m: 0.25, height_m: 4.0}
  - {type: sphere, name: tree-6-crown, center_ned_m: [57.0, 6.0, -5.0], radius_m: 1.8}
  - {type: cylinder, name: tree-7-trunk, center_ned_m: [-7.5, -18.0, -2.0], radius_m: 0.25, height_m: 4.0}
  - {type: sphere, name: tree-7-crown, center_ned_m: [-7.5, -18.0, -5.0], radius_m: 1.8}
  # Street furniture: the car and the garden fence are low enough to overfly at 3 m.
  - {type: box, name: parked-car, center_ned_m: [30.0, -13.0, -0.75], size_m: [4.5, 1.8, 1.5]}
  - {type: cylinder, name: lamp-post, center_ned_m: [20.0, 7.5, -3.5], radius_m: 0.15, height_m: 7.0}
  - {type: box, name: garden-fence, center_ned_m: [-7.0, 20.0, -0.6], size_m: [0.2, 14.0, 1.2]}
random_drones:
  count: 0  # 0, 1 or 2: seed 003's three scenarios
  regions:  # the roads the random drones keep to; drone i uses region i
    - {north_min_m: 4.0, north_max_m: 46.0, east_min_m: 8.0, east_max_m: 14.0}  # east street
    - {north_min_m: 4.0, north_max_m: 46.0, east_min_m: -14.0, east_max_m: -8.0}  # west street
  speed_mps: 2.0
  radius_m: 0.3
  altitude_m: 3.0
  seed: 3
fence:
  polygon_ne_m: [[-12.0, -32.0], [-12.0, 32.0], [62.0, 32.0], [62.0, -32.0]]
  min_alt_m: 0.0
  max_alt_m: 6.0
