# camquad: 1.5 kg 450 mm quad on JSBSim's F450 motors and props.
# Roll/pitch angular acceleration per unit torque is about 4x lower than racer5's and the
# motor time constant twice as long (58 ms), hence the rate gains.
params:
  THR_MDL_FAC: 0.76        # least squares fit of its static thrust curve
  MPC_THR_HOVER: 0.24      # 14.7 N of 61.1 N static maximum
  MC_ROLLRATE_P: 0.15
  MC_ROLLRATE_I: 0.15
  MC_ROLLRATE_D: 0.004
  MC_PITCHRATE_P: 0.15
  MC_PITCHRATE_I: 0.15
  MC_PITCHRATE_D: 0.004
  MC_YAWRATE_P: 0.4
  MC_YAWRATE_I: 0.3
  MC_YAWRATE_FF: 0.03
