# Data the simulator needs beside the JSBSim model. Lengths in metres.
name: camquad
description: 450 mm camera quad, 1.5 kg, quad-X (JSBSim F450 motors and props)
collision_radius_m: 0.30
motor_count: 4
engine_dir: jsbsim   # DJI_E305 / DJI_9450 come from the jsbsim wheel's own engine folder
battery: {cells: 4, capacity_mah: 5000, internal_resistance_ohm: 0.02}
camera: {position_frd_m: [0.12, 0.0, 0.05], pitch_deg: 0.0}
