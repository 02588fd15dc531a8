<?xml version="1.0"?>
<!--
  flightrl rc-heli: tail rotor, geared to the main rotor (4.88 : 1), for JSBSim's FGRotor.
  Every number and its source is in ../README.md.
-->
<rotor name="rc-heli tail rotor">
  <diameter unit="M"> 0.278 </diameter>
  <numblades> 2 </numblades>
  <!-- motor rpm / tail rotor rpm = 9.333 / 4.88 -->
  <gearratio> 1.9125 </gearratio>
  <nominalrpm> 8784.0 </nominalrpm>
  <maxrpm> 13176.0 </maxrpm>
  <chord unit="M"> 0.028 </chord>
  <liftcurveslope> 5.0 </liftcurveslope>
  <twist unit="RAD"> 0.0 </twist>
  <hingeoffset unit="M"> 0.0 </hingeoffset>
  <!-- blade 0.012 kg from r = 0.035 to 0.139 m -->
  <flappingmoment unit="KG*M2"> 0.0001016 </flappingmoment>
  <!-- 0.012 kg x 0.087 m = 0.00104 kg m, in slug ft -->
  <massmoment> 0.000234 </massmoment>
  <polarmoment unit="KG*M2"> 0.00025 </polarmoment>
  <inflowlag> 0.01 </inflowlag>
  <tiplossfactor> 0.97 </tiplossfactor>
  <ExternalRPM> 0 </ExternalRPM>
  <controlmap> TAIL </controlmap>
</rotor>
