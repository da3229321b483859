# racer5: the declared defaults are tuned for it, except the horizontal position gain.
# MPC_XY_P 1.5 (PX4's default 0.95): the waypoint racer's cross-track error on circle4, seed 0,
# falls from 0.23 m RMS (0.50 m max) to 0.15 m (0.36 m max); with 0.95 one race in ten per
# course clipped a gate frame (python -m autopilot.evaluate, docs/results.md).
params:
  MPC_XY_P: 1.5
