# Data the simulator needs beside the JSBSim model. Lengths in metres.
name: racer5
description: 5-inch racing quad, 0.8 kg, quad-X
collision_radius_m: 0.15        # sphere used by the referee (half the prop-tip span)
motor_count: 4
battery: {cells: 4, capacity_mah: 1300, internal_resistance_ohm: 0.025}
camera: {position_frd_m: [0.06, 0.0, -0.02], pitch_deg: 20.0}
engine_dir: engine
