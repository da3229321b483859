<?xml version="1.0"?>
<!--
  racer5: a 5-inch-class racing quadrotor for mavrace.
  0.80 kg all-up, four 2306-class 2300 KV brushless motors on 4S with 5.1-inch two-blade props.
  JSBSim structural frame: x aft, y right, z up, metres. Motor order and spin follow PX4 quad-X:
  1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW (seen from above).
-->
<fdm_config name="racer5" version="2.0" release="BETA">
  <fileheader>
    <author>mavrace</author>
    <description>5-inch racing quadrotor, quad-X, 0.8 kg, static thrust-to-weight about 6.5</description>
  </fileheader>

  <metrics>
    <!-- Reference area and length for the body drag: frontal area of a 5-inch frame. -->
    <wingarea unit="M2"> 0.012 </wingarea>
    <wingspan unit="M"> 0.22 </wingspan>
    <chord unit="M"> 0.22 </chord>
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> -0.05 </x> <y> 0 </y> <z> 0.02 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <emptywt unit="KG"> 0.80 </emptywt>
    <location name="CG" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <!-- Arms of 0.11 m (220 mm wheelbase), 35 g motors, 200 g battery on top. -->
    <ixx unit="KG*M2"> 0.0021 </ixx>
    <iyy unit="KG*M2"> 0.0023 </iyy>
    <izz unit="KG*M2"> 0.0038 </izz>
    <ixy unit="KG*M2"> 0 </ixy> <ixz unit="KG*M2"> 0 </ixz> <iyz unit="KG*M2"> 0 </iyz>
  </mass_balance>

  <ground_reactions>
    <!-- Four feet under the arms. Structure contacts: friction in every direction, no rolling.
         Spring and damper give 2.5 mm static deflection and near-critical damping. -->
    <contact type="STRUCTURE" name="foot_fr">
      <location unit="M"> <x> -0.06 </x> <y> 0.06 </y> <z> -0.035 </z> </location>
      <static_friction> 0.9 </static_friction> <dynamic_friction> 0.6 </dynamic_friction>
      <spring_coeff unit="N/M"> 800 </spring_coeff> <damping_coeff unit="N/M/SEC"> 25 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot_rl">
      <location unit="M"> <x> 0.06 </x> <y> -0.06 </y> <z> -0.035 </z> </location>
      <static_friction> 0.9 </static_friction> <dynamic_friction> 0.6 </dynamic_friction>
      <spring_coeff unit="N/M"> 800 </spring_coeff> <damping_coeff unit="N/M/SEC"> 25 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot_fl">
      <location unit="M"> <x> -0.06 </x> <y> -0.06 </y> <z> -0.035 </z> </location>
      <static_friction> 0.9 </static_friction> <dynamic_friction> 0.6 </dynamic_friction>
      <spring_coeff unit="N/M"> 800 </spring_coeff> <damping_coeff unit="N/M/SEC"> 25 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot_rr">
      <location unit="M"> <x> 0.06 </x> <y> 0.06 </y> <z> -0.035 </z> </location>
      <static_friction> 0.9 </static_friction> <dynamic_friction> 0.6 </dynamic_friction>
      <spring_coeff unit="N/M"> 800 </spring_coeff> <damping_coeff unit="N/M/SEC"> 25 </damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion>
    <engine file="racer_2306_2300kv" name="motor1_front_right">
      <thruster file="racer_prop_5x4p5">
        <location unit="M"> <x> -0.078 </x> <y> 0.078 </y> <z> 0.02 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 90 </pitch> <yaw> 0 </yaw> </orient>
        <sense> 1 </sense>
      </thruster>
    </engine>
    <engine file="racer_2306_2300kv" name="motor2_rear_left">
      <thruster file="racer_prop_5x4p5">
        <location unit="M"> <x> 0.078 </x> <y> -0.078 </y> <z> 0.02 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 90 </pitch> <yaw> 0 </yaw> </orient>
        <sense> 1 </sense>
      </thruster>
    </engine>
    <engine file="racer_2306_2300kv" name="motor3_front_left">
      <thruster file="racer_prop_5x4p5">
        <location unit="M"> <x> -0.078 </x> <y> -0.078 </y> <z> 0.02 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 90 </pitch> <yaw> 0 </yaw> </orient>
        <sense> -1 </sense>
      </thruster>
    </engine>
    <engine file="racer_2306_2300kv" name="motor4_rear_right">
      <thruster file="racer_prop_5x4p5">
        <location unit="M"> <x> 0.078 </x> <y> 0.078 </y> <z> 0.02 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 90 </pitch> <yaw> 0 </yaw> </orient>
        <sense> -1 </sense>
      </thruster>
    </engine>
  </propulsion>

  <aerodynamics>
    <!-- Body drag only: D = qbar * S * CD with CD about 1.1 for a bluff frame with battery. -->
    <axis name="DRAG">
      <function name="aero/force/drag_body">
        <description>bluff-body drag of frame, battery and camera</description>
        <product> <property>aero/qbar-area</property> <value> 1.1 </value> </product>
      </function>
    </axis>
    <!-- Rotational damping from the spinning rotors, -c * rate (ft*lbf per rad/s). -->
    <axis name="ROLL">
      <function name="aero/moment/roll_damping">
        <product> <property>velocities/p-rad_sec</property> <value> -1.5e-4 </value> </product>
      </function>
    </axis>
    <axis name="PITCH">
      <function name="aero/moment/pitch_damping">
        <product> <property>velocities/q-rad_sec</property> <value> -1.5e-4 </value> </product>
      </function>
    </axis>
    <axis name="YAW">
      <function name="aero/moment/yaw_damping">
        <product> <property>velocities/r-rad_sec</property> <value> -1.0e-4 </value> </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
