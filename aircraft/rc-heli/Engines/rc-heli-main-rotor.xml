<?xml version="1.0"?>
<!--
  flightrl rc-heli: main rotor of a 700-class flybarless RC helicopter, for JSBSim's FGRotor.
  Symmetric, untwisted blades; every number and its source is in ../README.md.
-->
<rotor name="rc-heli main rotor">
  <diameter unit="M"> 1.58 </diameter>
  <numblades> 2 </numblades>
  <!-- motor rpm / rotor rpm: 12T pinion on a 112T main gear -->
  <gearratio> 9.333 </gearratio>
  <nominalrpm> 1800.0 </nominalrpm>
  <maxrpm> 2700.0 </maxrpm>
  <chord unit="M"> 0.058 </chord>
  <liftcurveslope> 5.5 </liftcurveslope>
  <twist unit="RAD"> 0.0 </twist>
  <!-- equivalent hinge offset of the stiff (rubber-damped) hub: 3.8% of R -->
  <hingeoffset unit="M"> 0.030 </hingeoffset>
  <!-- blade 0.16 kg from r = 0.11 to 0.79 m: I_b = m (r2^3 - r1^3) / (3 (r2 - r1)) -->
  <flappingmoment unit="KG*M2"> 0.03857 </flappingmoment>
  <!-- 0.16 kg x 0.45 m = 0.072 kg m, in slug ft (FGRotor takes no unit here) -->
  <massmoment> 0.016186 </massmoment>
  <!-- two blades 0.0771 + hub, grips and shaft 0.004 kg m^2 -->
  <polarmoment unit="KG*M2"> 0.0811 </polarmoment>
  <!-- motor rotor 1.2e-4 kg m^2 x 9.333^2 + gears and tail drive -->
  <gearmoment unit="KG*M2"> 0.012 </gearmoment>
  <!-- drivetrain friction, about 2% of the hover power -->
  <gearloss unit="WATTS"> 20.0 </gearloss>
  <!-- the "brake" carries the tail rotor's power into the drivetrain (see the FCS) -->
  <maxbrakepower unit="WATTS"> 2000.0 </maxbrakepower>
  <!-- uniform dynamic inflow, Pitt-Peters: 0.849 / (4 lambda_i Omega) at hover -->
  <inflowlag> 0.03 </inflowlag>
  <tiplossfactor> 0.97 </tiplossfactor>
</rotor>
