<?xml version="1.0"?>
<!--
  flightrl rc-heli: placeholder "engine" of the tail rotor. JSBSim attaches every thruster to an
  engine; the tail rotor is geared to the main rotor (ExternalRPM), so this engine's power is
  never used. Its throttle stays 0.
-->
<electric_engine name="rc-heli tail drive (geared to the main rotor)">
  <power unit="WATTS"> 1.0 </power>
</electric_engine>
