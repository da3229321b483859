<?xml version="1.0"?>
<!--
  camquad: a 450 mm camera quadrotor for mavrace, built on the figures of JSBSim's bundled F450
  (1.4 kg, DJI E305 motors with 9450 propellers; the engine files come from the jsbsim wheel).
  JSBSim structural frame: x aft, y right, z up, metres. Motor order and spin follow PX4 quad-X:
  1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW (seen from above).
-->
<fdm_config name="camquad" version="2.0" release="BETA">
  <fileheader>
    <author>mavrace</author>
    <description>450 mm camera quadrotor, quad-X, 1.5 kg with gimbal camera</description>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 0.04 </wingarea>
    <wingspan unit="M"> 0.45 </wingspan>
    <chord unit="M"> 0.45 </chord>
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> -0.1 </x> <y> 0 </y> <z> -0.05 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <emptywt unit="KG"> 1.5 </emptywt>
    <location name="CG" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <ixx unit="KG*M2"> 0.0190 </ixx>
    <iyy unit="KG*M2"> 0.0190 </iyy>
    <izz unit="KG*M2"> 0.0252 </izz>
    <ixy unit="KG*M2"> 0 </ixy> <ixz unit="KG*M2"> 0 </ixz> <iyz unit="KG*M2"> 0 </iyz>
  </mass_balance>

  <ground_reactions>
    <!-- Landing skids under the arms: 2.5 mm static deflection, near-critical damping. -->
    <contact type="STRUCTURE" name="foot_fr">
      <location unit="M"> <x> -0.11 </x> <y> 0.11 </y> <z> -0.15 </z> </location>
      <static_friction> 0.9 </static_friction> <dynamic_friction> 0.6 </dynamic_friction>
      <spring_coeff unit="N/M"> 1500 </spring_coeff> <damping_coeff unit="N/M/SEC"> 45 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot_rl">
      <location unit="M"> <x> 0.11 </x> <y> -0.11 </y> <z> -0.15 </z> </location>
      <static_friction> 0.9 </static_friction> <dynamic_friction> 0.6 </dynamic_friction>
      <spring_coeff unit="N/M"> 1500 </spring_coeff> <damping_coeff unit="N/M/SEC"> 45 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot_fl">
      <location unit="M"> <x> -0.11 </x> <y> -0.11 </y> <z> -0.15 </z> </location>
      <static_friction> 0.9 </static_friction> <dynamic_friction> 0.6 </dynamic_friction>
      <spring_coeff unit="N/M"> 1500 </spring_coeff> <damping_coeff unit="N/M/SEC"> 45 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot_rr">
      <location unit="M"> <x> 0.11 </x> <y> 0.11 </y> <z> -0.15 </z> </location>
      <static_friction> 0.9 </static_friction> <dynamic_friction> 0.6 </dynamic_friction>
      <spring_coeff unit="N/M"> 1500 </spring_coeff> <damping_coeff unit="N/M/SEC"> 45 </damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion>
    <engine file="DJI_E305" name="motor1_front_right">
      <thruster file="DJI_9450">
        <location unit="M"> <x> -0.1591 </x> <y> 0.1591 </y> <z> 0.025 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 90 </pitch> <yaw> 0 </yaw> </orient>
        <sense> 1 </sense>
      </thruster>
    </engine>
    <engine file="DJI_E305" name="motor2_rear_left">
      <thruster file="DJI_9450">
        <location unit="M"> <x> 0.1591 </x> <y> -0.1591 </y> <z> 0.025 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 90 </pitch> <yaw> 0 </yaw> </orient>
        <sense> 1 </sense>
      </thruster>
    </engine>
    <engine file="DJI_E305" name="motor3_front_left">
      <thruster file="DJI_9450">
        <location unit="M"> <x> -0.1591 </x> <y> -0.1591 </y> <z> 0.025 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 90 </pitch> <yaw> 0 </yaw> </orient>
        <sense> -1 </sense>
      </thruster>
    </engine>
    <engine file="DJI_E305" name="motor4_rear_right">
      <thruster file="DJI_9450">
        <location unit="M"> <x> 0.1591 </x> <y> 0.1591 </y> <z> 0.025 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 90 </pitch> <yaw> 0 </yaw> </orient>
        <sense> -1 </sense>
      </thruster>
    </engine>
  </propulsion>

  <aerodynamics>
    <axis name="DRAG">
      <function name="aero/force/drag_body">
        <description>bluff-body drag of frame, battery and gimbal</description>
        <product> <property>aero/qbar-area</property> <value> 1.0 </value> </product>
      </function>
    </axis>
    <axis name="ROLL">
      <function name="aero/moment/roll_damping">
        <product> <property>velocities/p-rad_sec</property> <value> -1.0e-3 </value> </product>
      </function>
    </axis>
    <axis name="PITCH">
      <function name="aero/moment/pitch_damping">
        <product> <property>velocities/q-rad_sec</property> <value> -1.0e-3 </value> </product>
      </function>
    </axis>
    <axis name="YAW">
      <function name="aero/moment/yaw_damping">
        <product> <property>velocities/r-rad_sec</property> <value> -7.0e-4 </value> </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
