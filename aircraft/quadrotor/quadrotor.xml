<?xml version="1.0"?>
<!--
  flightrl quadrotor: an X-frame quadrotor of the F450 class, written for flightrl.
  Every number, its unit and its source are documented in README.md next to this file.

  Frames. Structural frame (JSBSim): x aft, y right, z up, origin at the CG.
  Motor order (viewed from above, nose forward) and spin direction:
    0 front-right (CCW)   1 rear-left (CCW)   2 front-left (CW)   3 rear-right (CW)
  Control: fcs/motor-cmd-norm[i] in [0, 1] (values outside are clipped). No stabiliser.
-->
<fdm_config name="flightrl quadrotor" version="2.0" release="BETA">
  <fileheader>
    <author>flightrl developers</author>
    <filecreationdate>2026-12-14</filecreationdate>
    <version>1.0</version>
    <description>X-frame 1.4 kg quadrotor, 450 mm wheelbase, 10x4.5 propellers, T/W 4.0</description>
  </fileheader>

  <metrics>
    <!-- Reference area = four rotor discs; span and chord = tip-to-tip size and prop diameter. -->
    <wingarea unit="M2"> 0.2027 </wingarea>
    <wingspan unit="M"> 0.704 </wingspan>
    <chord unit="M"> 0.254 </chord>
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <ixx unit="KG*M2"> 0.019 </ixx>
    <iyy unit="KG*M2"> 0.019 </iyy>
    <izz unit="KG*M2"> 0.025 </izz>
    <ixy unit="KG*M2"> 0 </ixy>
    <ixz unit="KG*M2"> 0 </ixz>
    <iyz unit="KG*M2"> 0 </iyz>
    <emptywt unit="KG"> 1.4 </emptywt>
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
    <!-- Four landing-gear feet 0.10 m below the CG; stiff, well damped, high friction. -->
    <contact type="STRUCTURE" name="foot front-right">
      <location unit="M"> <x> -0.12 </x> <y> 0.12 </y> <z> -0.10 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot rear-left">
      <location unit="M"> <x> 0.12 </x> <y> -0.12 </y> <z> -0.10 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot front-left">
      <location unit="M"> <x> -0.12 </x> <y> -0.12 </y> <z> -0.10 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot rear-right">
      <location unit="M"> <x> 0.12 </x> <y> 0.12 </y> <z> -0.10 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
    </contact>
  </ground_reactions>

  <external_reactions>
    <!-- Rotor thrust along body -z (FRD), i.e. up; magnitudes come from the motors system. -->
    <force name="rotor0" frame="BODY" unit="LBS">
      <location unit="M"> <x> -0.1591 </x> <y> 0.1591 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor1" frame="BODY" unit="LBS">
      <location unit="M"> <x> 0.1591 </x> <y> -0.1591 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor2" frame="BODY" unit="LBS">
      <location unit="M"> <x> -0.1591 </x> <y> -0.1591 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor3" frame="BODY" unit="LBS">
      <location unit="M"> <x> 0.1591 </x> <y> 0.1591 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <!-- Rotor drag torque reacts on the body opposite to the spin: a CCW rotor (seen from
         above) yaws the body clockwise, which is +z in the FRD body frame. -->
    <moment name="drag0" frame="BODY" unit="LBSFT">
      <direction> <x> 0 </x> <y> 0 </y> <z> 1 </z> </direction>
    </moment>
    <moment name="drag1" frame="BODY" unit="LBSFT">
      <direction> <x> 0 </x> <y> 0 </y> <z> 1 </z> </direction>
    </moment>
    <moment name="drag2" frame="BODY" unit="LBSFT">
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </moment>
    <moment name="drag3" frame="BODY" unit="LBSFT">
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </moment>
  </external_reactions>

  <propulsion/>

  <system name="motors">
    <!-- Inputs: normalised rotor-speed commands (0 = stopped, 1 = full speed). -->
    <property value="0"> fcs/motor-cmd-norm[0] </property>
    <property value="0"> fcs/motor-cmd-norm[1] </property>
    <property value="0"> fcs/motor-cmd-norm[2] </property>
    <property value="0"> fcs/motor-cmd-norm[3] </property>
    <!-- Motor perturbations (domain randomisation, flightrl.sim.perturb): motor i's thrust
         coefficient scale (1 = nominal) and its speed lag's c1 = 1 / tau (1/s, 28.57 = 35 ms). -->
    <property value="1"> motors/thrust-scale[0] </property>
    <property value="1"> motors/thrust-scale[1] </property>
    <property value="1"> motors/thrust-scale[2] </property>
    <property value="1"> motors/thrust-scale[3] </property>
    <property value="28.57"> motors/speed-lag-c1[0] </property>
    <property value="28.57"> motors/speed-lag-c1[1] </property>
    <property value="28.57"> motors/speed-lag-c1[2] </property>
    <property value="28.57"> motors/speed-lag-c1[3] </property>
    <!-- Propeller constants (10 x 4.5 in): D = 0.254 m, C_T0 = 0.12, C_P0 = 0.050, J0 = 0.73. -->
    <!-- Full-command speed 149.8 rev/s gives T/W = 4.0 at sea level (see README.md). -->
    <property value="149.8"> motors/max-rps </property>
    <property value="0.18542"> motors/d-j0 </property>
    <channel name="air density terms">
      <fcs_function name="motors/rho-kgm3">
        <function> <product> <property> atmosphere/rho-slugs_ft3 </property> <value> 515.3788 </value> </product> </function>
      </fcs_function>
      <!-- rho * D^4 * C_T0 with D^4 = 0.00416231 m^4 -->
      <fcs_function name="motors/rho-d4-ct0">
        <function> <product> <property> motors/rho-kgm3 </property> <value> 0.000499477 </value> </product> </function>
      </fcs_function>
      <!-- rho * D^5 * C_P0 / (2 pi) with D^5 = 0.00105723 m^5 -->
      <fcs_function name="motors/rho-d5-cq0">
        <function> <product> <property> motors/rho-kgm3 </property> <value> 8.41315e-06 </value> </product> </function>
      </fcs_function>
    </channel>
    <channel name="motor 0 (front-right)">
      <!-- ESC + motor: first-order lag of the normalised rotor speed, tau = 35 ms. -->
      <lag_filter name="motors/speed-norm[0]">
        <input> fcs/motor-cmd-norm[0] </input>
        <c1> motors/speed-lag-c1[0] </c1>
        <clipto> <min> 0 </min> <max> 1 </max> </clipto>
      </lag_filter>
      <fcs_function name="motors/rps[0]">
        <function> <product> <property> motors/speed-norm[0] </property> <property> motors/max-rps </property> </product> </function>
      </fcs_function>
      <fcs_function name="motors/rpm[0]">
        <function> <product> <property> motors/rps[0] </property> <value> 60 </value> </product> </function>
      </fcs_function>
      <!-- Axial air speed through the disc (m/s, positive = climbing into the disc), including
           the rotor's own motion from body rates: w_i = w + p*y_i - q*x_i (FRD, x_i=+0.1591, y_i=+0.1591 m). -->
      <fcs_function name="motors/axial-speed-mps[0]">
        <function>
          <product>
            <value> -0.3048 </value>
            <sum>
              <property> velocities/w-aero-fps </property>
              <product> <property> velocities/p-rad_sec </property> <value> 0.521982 </value> </product>
              <product> <property> velocities/q-rad_sec </property> <value> -0.521982 </value> </product>
            </sum>
          </product>
        </function>
      </fcs_function>
      <!-- Thrust T = rho D^4 C_T0 (n^2 - n V / (D J0)) k_i >= 0, C_T falling linearly with J;
           k_i = motors/thrust-scale[i] (1 nominally). -->
      <fcs_function name="motors/thrust-n[0]">
        <function>
          <max>
            <value> 0 </value>
            <product>
              <property> motors/rho-d4-ct0 </property>
              <difference>
                <pow> <property> motors/rps[0] </property> <value> 2 </value> </pow>
                <quotient>
                  <product> <property> motors/rps[0] </property> <property> motors/axial-speed-mps[0] </property> </product>
                  <property> motors/d-j0 </property>
                </quotient>
              </difference>
              <property> motors/thrust-scale[0] </property>
            </product>
          </max>
        </function>
        <output> motors/thrust-out-n[0] </output>
      </fcs_function>
      <pure_gain name="motors/thrust-lbs[0]">
        <input> motors/thrust-n[0] </input>
        <gain> 0.224809 </gain>
        <output> external_reactions/rotor0/magnitude </output>
      </pure_gain>
      <!-- Rotor drag torque Q = rho D^5 C_P0 / (2 pi) n^2, reacted on the body (yaw). -->
      <fcs_function name="motors/torque-nm[0]">
        <function>
          <product> <property> motors/rho-d5-cq0 </property> <pow> <property> motors/rps[0] </property> <value> 2 </value> </pow> </product>
        </function>
      </fcs_function>
      <pure_gain name="motors/torque-lbsft[0]">
        <input> motors/torque-nm[0] </input>
        <gain> 0.737562 </gain>
        <output> external_reactions/drag0/magnitude-lbsft </output>
      </pure_gain>
    </channel>
    <channel name="motor 1 (rear-left)">
      <!-- ESC + motor: first-order lag of the normalised rotor speed, tau = 35 ms. -->
      <lag_filter name="motors/speed-norm[1]">
        <input> fcs/motor-cmd-norm[1] </input>
        <c1> motors/speed-lag-c1[1] </c1>
        <clipto> <min> 0 </min> <max> 1 </max> </clipto>
      </lag_filter>
      <fcs_function name="motors/rps[1]">
        <function> <product> <property> motors/speed-norm[1] </property> <property> motors/max-rps </property> </product> </function>
      </fcs_function>
      <fcs_function name="motors/rpm[1]">
        <function> <product> <property> motors/rps[1] </property> <value> 60 </value> </product> </function>
      </fcs_function>
      <!-- Axial air speed through the disc (m/s, positive = climbing into the disc), including
           the rotor's own motion from body rates: w_i = w + p*y_i - q*x_i (FRD, x_i=-0.1591, y_i=-0.1591 m). -->
      <fcs_function name="motors/axial-speed-mps[1]">
        <function>
          <product>
            <value> -0.3048 </value>
            <sum>
              <property> velocities/w-aero-fps </property>
              <product> <property> velocities/p-rad_sec </property> <value> -0.521982 </value> </product>
              <product> <property> velocities/q-rad_sec </property> <value> 0.521982 </value> </product>
            </sum>
          </product>
        </function>
      </fcs_function>
      <!-- Thrust T = rho D^4 C_T0 (n^2 - n V / (D J0)) k_i >= 0, C_T falling linearly with J;
           k_i = motors/thrust-scale[i] (1 nominally). -->
      <fcs_function name="motors/thrust-n[1]">
        <function>
          <max>
            <value> 0 </value>
            <product>
              <property> motors/rho-d4-ct0 </property>
              <difference>
                <pow> <property> motors/rps[1] </property> <value> 2 </value> </pow>
                <quotient>
                  <product> <property> motors/rps[1] </property> <property> motors/axial-speed-mps[1] </property> </product>
                  <property> motors/d-j0 </property>
                </quotient>
              </difference>
              <property> motors/thrust-scale[1] </property>
            </product>
          </max>
        </function>
        <output> motors/thrust-out-n[1] </output>
      </fcs_function>
      <pure_gain name="motors/thrust-lbs[1]">
        <input> motors/thrust-n[1] </input>
        <gain> 0.224809 </gain>
        <output> external_reactions/rotor1/magnitude </output>
      </pure_gain>
      <!-- Rotor drag torque Q = rho D^5 C_P0 / (2 pi) n^2, reacted on the body (yaw). -->
      <fcs_function name="motors/torque-nm[1]">
        <function>
          <product> <property> motors/rho-d5-cq0 </property> <pow> <property> motors/rps[1] </property> <value> 2 </value> </pow> </product>
        </function>
      </fcs_function>
      <pure_gain name="motors/torque-lbsft[1]">
        <input> motors/torque-nm[1] </input>
        <gain> 0.737562 </gain>
        <output> external_reactions/drag1/magnitude-lbsft </output>
      </pure_gain>
    </channel>
    <channel name="motor 2 (front-left)">
      <!-- ESC + motor: first-order lag of the normalised rotor speed, tau = 35 ms. -->
      <lag_filter name="motors/speed-norm[2]">
        <input> fcs/motor-cmd-norm[2] </input>
        <c1> motors/speed-lag-c1[2] </c1>
        <clipto> <min> 0 </min> <max> 1 </max> </clipto>
      </lag_filter>
      <fcs_function name="motors/rps[2]">
        <function> <product> <property> motors/speed-norm[2] </property> <property> motors/max-rps </property> </product> </function>
      </fcs_function>
      <fcs_function name="motors/rpm[2]">
        <function> <product> <property> motors/rps[2] </property> <value> 60 </value> </product> </function>
      </fcs_function>
      <!-- Axial air speed through the disc (m/s, positive = climbing into the disc), including
           the rotor's own motion from body rates: w_i = w + p*y_i - q*x_i (FRD, x_i=+0.1591, y_i=-0.1591 m). -->
      <fcs_function name="motors/axial-speed-mps[2]">
        <function>
          <product>
            <value> -0.3048 </value>
            <sum>
              <property> velocities/w-aero-fps </property>
              <product> <property> velocities/p-rad_sec </property> <value> -0.521982 </value> </product>
              <product> <property> velocities/q-rad_sec </property> <value> -0.521982 </value> </product>
            </sum>
          </product>
        </function>
      </fcs_function>
      <!-- Thrust T = rho D^4 C_T0 (n^2 - n V / (D J0)) k_i >= 0, C_T falling linearly with J;
           k_i = motors/thrust-scale[i] (1 nominally). -->
      <fcs_function name="motors/thrust-n[2]">
        <function>
          <max>
            <value> 0 </value>
            <product>
              <property> motors/rho-d4-ct0 </property>
              <difference>
                <pow> <property> motors/rps[2] </property> <value> 2 </value> </pow>
                <quotient>
                  <product> <property> motors/rps[2] </property> <property> motors/axial-speed-mps[2] </property> </product>
                  <property> motors/d-j0 </property>
                </quotient>
              </difference>
              <property> motors/thrust-scale[2] </property>
            </product>
          </max>
        </function>
        <output> motors/thrust-out-n[2] </output>
      </fcs_function>
      <pure_gain name="motors/thrust-lbs[2]">
        <input> motors/thrust-n[2] </input>
        <gain> 0.224809 </gain>
        <output> external_reactions/rotor2/magnitude </output>
      </pure_gain>
      <!-- Rotor drag torque Q = rho D^5 C_P0 / (2 pi) n^2, reacted on the body (yaw). -->
      <fcs_function name="motors/torque-nm[2]">
        <function>
          <product> <property> motors/rho-d5-cq0 </property> <pow> <property> motors/rps[2] </property> <value> 2 </value> </pow> </product>
        </function>
      </fcs_function>
      <pure_gain name="motors/torque-lbsft[2]">
        <input> motors/torque-nm[2] </input>
        <gain> 0.737562 </gain>
        <output> external_reactions/drag2/magnitude-lbsft </output>
      </pure_gain>
    </channel>
    <channel name="motor 3 (rear-right)">
      <!-- ESC + motor: first-order lag of the normalised rotor speed, tau = 35 ms. -->
      <lag_filter name="motors/speed-norm[3]">
        <input> fcs/motor-cmd-norm[3] </input>
        <c1> motors/speed-lag-c1[3] </c1>
        <clipto> <min> 0 </min> <max> 1 </max> </clipto>
      </lag_filter>
      <fcs_function name="motors/rps[3]">
        <function> <product> <property> motors/speed-norm[3] </property> <property> motors/max-rps </property> </product> </function>
      </fcs_function>
      <fcs_function name="motors/rpm[3]">
        <function> <product> <property> motors/rps[3] </property> <value> 60 </value> </product> </function>
      </fcs_function>
      <!-- Axial air speed through the disc (m/s, positive = climbing into the disc), including
           the rotor's own motion from body rates: w_i = w + p*y_i - q*x_i (FRD, x_i=-0.1591, y_i=+0.1591 m). -->
      <fcs_function name="motors/axial-speed-mps[3]">
        <function>
          <product>
            <value> -0.3048 </value>
            <sum>
              <property> velocities/w-aero-fps </property>
              <product> <property> velocities/p-rad_sec </property> <value> 0.521982 </value> </product>
              <product> <property> velocities/q-rad_sec </property> <value> 0.521982 </value> </product>
            </sum>
          </product>
        </function>
      </fcs_function>
      <!-- Thrust T = rho D^4 C_T0 (n^2 - n V / (D J0)) k_i >= 0, C_T falling linearly with J;
           k_i = motors/thrust-scale[i] (1 nominally). -->
      <fcs_function name="motors/thrust-n[3]">
        <function>
          <max>
            <value> 0 </value>
            <product>
              <property> motors/rho-d4-ct0 </property>
              <difference>
                <pow> <property> motors/rps[3] </property> <value> 2 </value> </pow>
                <quotient>
                  <product> <property> motors/rps[3] </property> <property> motors/axial-speed-mps[3] </property> </product>
                  <property> motors/d-j0 </property>
                </quotient>
              </difference>
              <property> motors/thrust-scale[3] </property>
            </product>
          </max>
        </function>
        <output> motors/thrust-out-n[3] </output>
      </fcs_function>
      <pure_gain name="motors/thrust-lbs[3]">
        <input> motors/thrust-n[3] </input>
        <gain> 0.224809 </gain>
        <output> external_reactions/rotor3/magnitude </output>
      </pure_gain>
      <!-- Rotor drag torque Q = rho D^5 C_P0 / (2 pi) n^2, reacted on the body (yaw). -->
      <fcs_function name="motors/torque-nm[3]">
        <function>
          <product> <property> motors/rho-d5-cq0 </property> <pow> <property> motors/rps[3] </property> <value> 2 </value> </pow> </product>
        </function>
      </fcs_function>
      <pure_gain name="motors/torque-lbsft[3]">
        <input> motors/torque-nm[3] </input>
        <gain> 0.737562 </gain>
        <output> external_reactions/drag3/magnitude-lbsft </output>
      </pure_gain>
    </channel>
  </system>

  <aerodynamics>
    <!-- Body-axis forces (lbf) and moments (lbf ft); see README.md for the sources. -->
    <axis name="X">
      <function name="aero/force/x-rotor-drag-lbs">
        <description>Rotor H-force drag, -0.35 N/(m/s) * u</description>
        <product> <value> -0.023983 </value> <property> velocities/u-aero-fps </property> </product>
      </function>
      <function name="aero/force/x-parasitic-lbs">
        <description>Frame drag, Cd A = 0.02 m^2</description>
        <product> <value> -0.107639 </value> <property> atmosphere/rho-slugs_ft3 </property>
          <property> velocities/u-aero-fps </property> <abs> <property> velocities/u-aero-fps </property> </abs> </product>
      </function>
    </axis>
    <axis name="Y">
      <function name="aero/force/y-rotor-drag-lbs">
        <description>Rotor H-force drag, -0.35 N/(m/s) * v</description>
        <product> <value> -0.023983 </value> <property> velocities/v-aero-fps </property> </product>
      </function>
      <function name="aero/force/y-parasitic-lbs">
        <description>Frame drag, Cd A = 0.02 m^2</description>
        <product> <value> -0.107639 </value> <property> atmosphere/rho-slugs_ft3 </property>
          <property> velocities/v-aero-fps </property> <abs> <property> velocities/v-aero-fps </property> </abs> </product>
      </function>
    </axis>
    <axis name="Z">
      <function name="aero/force/z-drag-lbs">
        <description>Vertical frame drag, -0.10 N/(m/s) * w</description>
        <product> <value> -0.006852 </value> <property> velocities/w-aero-fps </property> </product>
      </function>
      <function name="aero/force/z-parasitic-lbs">
        <description>Frame drag, Cd A = 0.04 m^2</description>
        <product> <value> -0.215278 </value> <property> atmosphere/rho-slugs_ft3 </property>
          <property> velocities/w-aero-fps </property> <abs> <property> velocities/w-aero-fps </property> </abs> </product>
      </function>
    </axis>
    <axis name="ROLL">
      <function name="aero/moment/roll-damping-lbsft">
        <description>Blade flapping and frame damping, -0.02 N m s/rad * p</description>
        <product> <value> -0.014751 </value> <property> velocities/p-rad_sec </property> </product>
      </function>
    </axis>
    <axis name="PITCH">
      <function name="aero/moment/pitch-damping-lbsft">
        <description>Blade flapping and frame damping, -0.02 N m s/rad * q</description>
        <product> <value> -0.014751 </value> <property> velocities/q-rad_sec </property> </product>
      </function>
    </axis>
    <axis name="YAW">
      <function name="aero/moment/yaw-damping-lbsft">
        <description>Rotor and frame yaw damping, -0.01 N m s/rad * r</description>
        <product> <value> -0.007376 </value> <property> velocities/r-rad_sec </property> </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
