<?xml version="1.0"?>
<!--
  flightrl rc-heli: a 5 kg, 700-class flybarless aerobatic RC helicopter (T-Rex 700 / XCell class)
  on JSBSim's rotor thruster (FGRotor), written for flightrl. Every number, its unit and its
  source are documented in README.md next to this file.

  Frames. Structural frame (JSBSim): x aft, y right, z up, metres, origin at the CG.
  Main rotor: 2 symmetric untwisted blades, R = 0.79 m, 1800 rpm, turning clockwise seen from
  above (sense -1). Tail rotor: R = 0.139 m, geared 4.88 : 1 to the main rotor, thrust to the left.

  Pilot inputs, normalised to [-1, 1] (values outside are clipped):
    fcs/collective-cmd-norm           main rotor collective, -12 .. +12 deg (+ = up thrust)
    fcs/cyclic-lateral-cmd-norm       lateral cyclic, -12 .. +12 deg        (+ = roll right)
    fcs/cyclic-longitudinal-cmd-norm  longitudinal cyclic, -12 .. +12 deg   (+ = nose down)
    fcs/tail-pitch-cmd-norm           tail rotor pitch, -25 .. +25 deg      (+ = nose right)
  Governor: fcs/governor-active-norm (1 = on, the default), set point fcs/governor-rpm-cmd.
  With the governor off the throttle is fcs/throttle-cmd-norm.
-->
<fdm_config name="flightrl rc-heli" version="2.0" release="BETA">
  <fileheader>
    <author>flightrl developers</author>
    <filecreationdate>2026-12-20</filecreationdate>
    <version>1.0</version>
    <description>5 kg 700-class flybarless RC helicopter: R 0.79 m at 1800 rpm, collective and cyclic +-12 deg, governed 5 kW motor</description>
  </fileheader>

  <metrics>
    <!-- Reference area = main rotor disc; span = rotor tip to tip (scales JSBSim's turbulence). -->
    <wingarea unit="M2"> 1.9607 </wingarea>
    <wingspan unit="M"> 1.58 </wingspan>
    <chord unit="M"> 0.058 </chord>
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <!-- Whole helicopter (fuselage, blades, tail); scaled from the X-Cell 60 (README.md). -->
    <ixx unit="KG*M2"> 0.11 </ixx>
    <iyy unit="KG*M2"> 0.21 </iyy>
    <izz unit="KG*M2"> 0.17 </izz>
    <ixy unit="KG*M2"> 0 </ixy>
    <ixz unit="KG*M2"> 0 </ixz>
    <iyz unit="KG*M2"> 0 </iyz>
    <emptywt unit="KG"> 5.0 </emptywt>
    <location name="CG" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <!-- Mass and inertia perturbations (domain randomisation, flightrl.sim.perturb), all 0 kg
         nominally: a point mass at the CG changes the mass only; each pair at +-0.5 m on one
         axis adds inertia about the other two (its mass is taken back at the CG). Weights
         may be negative. Set at run time: inertia/pointmass-weight-lbs[i], i = 0..6. -->
    <pointmass name="mass offset">
      <weight unit="KG"> 0 </weight>
      <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    </pointmass>
    <pointmass name="inertia x+"> <weight unit="KG"> 0 </weight> <location unit="M"> <x> 0.5 </x> <y> 0 </y> <z> 0 </z> </location> </pointmass>
    <pointmass name="inertia x-"> <weight unit="KG"> 0 </weight> <location unit="M"> <x> -0.5 </x> <y> 0 </y> <z> 0 </z> </location> </pointmass>
    <pointmass name="inertia y+"> <weight unit="KG"> 0 </weight> <location unit="M"> <x> 0 </x> <y> 0.5 </y> <z> 0 </z> </location> </pointmass>
    <pointmass name="inertia y-"> <weight unit="KG"> 0 </weight> <location unit="M"> <x> 0 </x> <y> -0.5 </y> <z> 0 </z> </location> </pointmass>
    <pointmass name="inertia z+"> <weight unit="KG"> 0 </weight> <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0.5 </z> </location> </pointmass>
    <pointmass name="inertia z-"> <weight unit="KG"> 0 </weight> <location unit="M"> <x> 0 </x> <y> 0 </y> <z> -0.5 </z> </location> </pointmass>
  </mass_balance>

  <ground_reactions>
    <!-- Two skids, each touching at its front and rear end, 0.20 m below the CG. -->
    <contact type="STRUCTURE" name="skid left front">
      <location unit="M"> <x> -0.16 </x> <y> -0.12 </y> <z> -0.20 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 6000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="skid left rear">
      <location unit="M"> <x> 0.16 </x> <y> -0.12 </y> <z> -0.20 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 6000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="skid right front">
      <location unit="M"> <x> -0.16 </x> <y> 0.12 </y> <z> -0.20 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 6000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="skid right rear">
      <location unit="M"> <x> 0.16 </x> <y> 0.12 </y> <z> -0.20 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 6000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion>
    <!-- engine 0: the governed motor driving the main rotor -->
    <engine file="rc-heli-motor">
      <thruster file="rc-heli-main-rotor">
        <!-- hub 0.235 m above the CG -->
        <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0.235 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 90 </pitch> <yaw> 0 </yaw> </orient>
        <!-- clockwise seen from above, like the T-Rex 700 -->
        <sense> -1 </sense>
      </thruster>
    </engine>
    <!-- engine 1: placeholder engine of the tail rotor, which is geared to engine 0 -->
    <engine file="rc-heli-tail-drive">
      <thruster file="rc-heli-tail-rotor">
        <!-- 0.93 m behind the main shaft, 0.08 m above the CG -->
        <location unit="M"> <x> 0.93 </x> <y> 0 </y> <z> 0.08 </z> </location>
        <!-- positive pitch pushes the tail to the left: the nose yaws right -->
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> -90 </yaw> </orient>
        <sense> 1 </sense>
      </thruster>
    </engine>
  </propulsion>

  <system name="rc-heli flight controls">
    <!-- Pilot inputs, normalised. -->
    <property value="0"> fcs/collective-cmd-norm </property>
    <property value="0"> fcs/cyclic-lateral-cmd-norm </property>
    <property value="0"> fcs/cyclic-longitudinal-cmd-norm </property>
    <property value="0"> fcs/tail-pitch-cmd-norm </property>
    <!-- Rotor and servo perturbations (domain randomisation, flightrl.sim.perturb): each
         rotor's blade-pitch scale (1 = nominal: its thrust per unit of command) and the c1 =
         1 / tau (1/s) of its servos' lags (main: collective and both cyclic servos, 40 = 25 ms;
         tail: 66.7 = 15 ms). -->
    <property value="1"> fcs/main-rotor-pitch-scale </property>
    <property value="1"> fcs/tail-rotor-pitch-scale </property>
    <property value="40.0"> fcs/collective-servo-c1 </property>
    <property value="40.0"> fcs/cyclic-lateral-servo-c1 </property>
    <property value="40.0"> fcs/cyclic-longitudinal-servo-c1 </property>
    <property value="66.7"> fcs/tail-servo-c1 </property>

    <channel name="collective">
      <!-- +-12 deg = +-0.20944 rad of blade pitch -->
      <pure_gain name="fcs/collective-pitch-cmd-rad">
        <input> fcs/collective-cmd-norm </input>
        <gain> 0.20944 </gain>
        <clipto> <min> -0.20944 </min> <max> 0.20944 </max> </clipto>
      </pure_gain>
      <fcs_function name="fcs/collective-pitch-scaled-rad">
        <function> <product> <property> fcs/collective-pitch-cmd-rad </property> <property> fcs/main-rotor-pitch-scale </property> </product> </function>
      </fcs_function>
      <!-- swash-plate servos: first-order lag, tau = 25 ms -->
      <lag_filter name="fcs/collective-pitch-rad">
        <input> fcs/collective-pitch-scaled-rad </input>
        <c1> fcs/collective-servo-c1 </c1>
        <output> propulsion/engine[0]/collective-ctrl-rad </output>
      </lag_filter>
    </channel>

    <channel name="lateral cyclic">
      <!-- +-12 deg = +-0.20944 rad -->
      <pure_gain name="fcs/cyclic-lateral-cmd-rad">
        <input> fcs/cyclic-lateral-cmd-norm </input>
        <gain> 0.20944 </gain>
        <clipto> <min> -0.20944 </min> <max> 0.20944 </max> </clipto>
      </pure_gain>
      <lag_filter name="fcs/cyclic-lateral-servo-rad">
        <input> fcs/cyclic-lateral-cmd-rad </input>
        <c1> fcs/cyclic-lateral-servo-c1 </c1>
      </lag_filter>
      <!-- tip-path-plane response: FGRotor's flapping is quasi-steady, so the rotor's flapping
           time constant 16 / (gamma Omega) = 21.5 ms is applied here -->
      <lag_filter name="fcs/cyclic-lateral-rad">
        <input> fcs/cyclic-lateral-servo-rad </input>
        <c1> 46.5 </c1>
        <output> propulsion/engine[0]/lateral-ctrl-rad </output>
      </lag_filter>
    </channel>

    <channel name="longitudinal cyclic">
      <pure_gain name="fcs/cyclic-longitudinal-cmd-rad">
        <input> fcs/cyclic-longitudinal-cmd-norm </input>
        <gain> 0.20944 </gain>
        <clipto> <min> -0.20944 </min> <max> 0.20944 </max> </clipto>
      </pure_gain>
      <lag_filter name="fcs/cyclic-longitudinal-servo-rad">
        <input> fcs/cyclic-longitudinal-cmd-rad </input>
        <c1> fcs/cyclic-longitudinal-servo-c1 </c1>
      </lag_filter>
      <lag_filter name="fcs/cyclic-longitudinal-rad">
        <input> fcs/cyclic-longitudinal-servo-rad </input>
        <c1> 46.5 </c1>
        <output> propulsion/engine[0]/longitudinal-ctrl-rad </output>
      </lag_filter>
    </channel>

    <channel name="tail rotor">
      <!-- +-25 deg = +-0.436332 rad -->
      <pure_gain name="fcs/tail-pitch-cmd-rad">
        <input> fcs/tail-pitch-cmd-norm </input>
        <gain> 0.436332 </gain>
        <clipto> <min> -0.436332 </min> <max> 0.436332 </max> </clipto>
      </pure_gain>
      <fcs_function name="fcs/tail-pitch-scaled-rad">
        <function> <product> <property> fcs/tail-pitch-cmd-rad </property> <property> fcs/tail-rotor-pitch-scale </property> </product> </function>
      </fcs_function>
      <!-- tail servo: tau = 15 ms -->
      <lag_filter name="fcs/tail-pitch-rad">
        <input> fcs/tail-pitch-scaled-rad </input>
        <c1> fcs/tail-servo-c1 </c1>
        <output> propulsion/engine[1]/antitorque-ctrl-rad </output>
      </lag_filter>
    </channel>
  </system>

  <system name="rc-heli governor">
    <!-- Headspeed governor of the motor controller (ESC): PI on rotor rpm, writing the throttle
         (power fraction of the 5 kW motor). The motor is current-limited at low speed: it can
         give at most 40 N m at the rotor shaft, so the power available is min(5 kW, 40 N m x Omega). -->
    <property value="1"> fcs/governor-active-norm </property>
    <property value="1800"> fcs/governor-rpm-cmd </property>

    <channel name="rotor speed">
      <fcs_function name="fcs/rotor-rpm">
        <function> <property> propulsion/engine[0]/rotor-rpm </property> </function>
      </fcs_function>
      <fcs_function name="fcs/rotor-speed-norm">
        <function> <quotient> <property> fcs/rotor-rpm </property> <property> fcs/governor-rpm-cmd </property> </quotient> </function>
      </fcs_function>
      <!-- power-limit fraction: min(1, 40 N m x Omega / 5000 W), Omega = rpm x 2 pi / 60 -->
      <fcs_function name="fcs/motor-power-limit-norm">
        <function>
          <min>
            <value> 1.0 </value>
            <product> <property> fcs/rotor-rpm </property> <value> 0.000837758 </value> </product>
          </min>
        </function>
        <clipto> <min> 0.02 </min> <max> 1.0 </max> </clipto>
      </fcs_function>
    </channel>

    <channel name="governor">
      <fcs_function name="fcs/governor-rpm-error">
        <function> <difference> <property> fcs/governor-rpm-cmd </property> <property> fcs/rotor-rpm </property> </difference> </function>
      </fcs_function>
      <!-- integrator: reset while off, held during spool-up (|error| > 150 rpm), else running -->
      <switch name="fcs/governor-integrator-trigger">
        <default value="0"/>
        <test value="-1"> fcs/governor-active-norm LT 0.5 </test>
        <test logic="OR" value="1">
          fcs/governor-rpm-error GT 150
          fcs/governor-rpm-error LT -150
        </test>
      </switch>
      <pid name="fcs/governor-out-norm">
        <input> fcs/governor-rpm-error </input>
        <kp> 0.008 </kp>
        <ki> 0.08 </ki>
        <kd> 0.0 </kd>
        <trigger> fcs/governor-integrator-trigger </trigger>
        <clipto> <min> 0.0 </min> <max> 1.0 </max> </clipto>
      </pid>
      <switch name="fcs/throttle-demand-norm">
        <default value="fcs/throttle-cmd-norm[0]"/>
        <test value="fcs/governor-out-norm"> fcs/governor-active-norm GE 0.5 </test>
      </switch>
      <fcs_function name="fcs/throttle-norm">
        <function> <product> <property> fcs/throttle-demand-norm </property> <property> fcs/motor-power-limit-norm </property> </product> </function>
        <clipto> <min> 0.0 </min> <max> 1.0 </max> </clipto>
        <output> fcs/throttle-pos-norm[0] </output>
      </fcs_function>
    </channel>

    <channel name="tail rotor load">
      <!-- The tail rotor is geared to the main rotor, so FGRotor does not charge its power to the
           drivetrain. Do it here through the rotor brake input: P_tail = Q_tail x Omega_tail,
           as a fraction of the 2000 W brake power (lbf ft x rpm x 2 pi / 60 x 1.355818 W). -->
      <fcs_function name="fcs/tail-rotor-power-w">
        <function>
          <product>
            <property> propulsion/engine[1]/torque-lbsft </property>
            <property> propulsion/engine[1]/rotor-rpm </property>
            <value> 0.1419805 </value>
          </product>
        </function>
      </fcs_function>
      <pure_gain name="fcs/tail-rotor-load-norm">
        <input> fcs/tail-rotor-power-w </input>
        <gain> 0.0005 </gain>
        <clipto> <min> 0.0 </min> <max> 1.0 </max> </clipto>
        <output> propulsion/engine[0]/brake-ctrl-norm </output>
      </pure_gain>
    </channel>
  </system>

  <aerodynamics>
    <!-- Fuselage drag (body axes, lbf): -1/2 rho S |V| V with equivalent flat-plate areas
         S_x 0.072, S_y 0.158, S_z 0.108 m^2 (X-Cell 60 areas scaled by mass^(2/3), README.md).
         1/2 S in ft^2: 0.38750, 0.85035, 0.58125. -->
    <axis name="X">
      <function name="aero/force/x-fuselage-lbs">
        <product> <value> -0.38750 </value> <property> atmosphere/rho-slugs_ft3 </property>
          <property> velocities/u-aero-fps </property> <abs> <property> velocities/u-aero-fps </property> </abs> </product>
      </function>
    </axis>
    <axis name="Y">
      <function name="aero/force/y-fuselage-lbs">
        <product> <value> -0.85035 </value> <property> atmosphere/rho-slugs_ft3 </property>
          <property> velocities/v-aero-fps </property> <abs> <property> velocities/v-aero-fps </property> </abs> </product>
      </function>
    </axis>
    <axis name="Z">
      <function name="aero/force/z-fuselage-lbs">
        <product> <value> -0.58125 </value> <property> atmosphere/rho-slugs_ft3 </property>
          <property> velocities/w-aero-fps </property> <abs> <property> velocities/w-aero-fps </property> </abs> </product>
      </function>
    </axis>
    <axis name="YAW">
      <function name="aero/moment/yaw-fin-damping-lbsft">
        <description>Vertical fin and fuselage yaw damping, -0.02 N m s/rad * r</description>
        <product> <value> -0.014751 </value> <property> velocities/r-aero-rad_sec </property> </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
