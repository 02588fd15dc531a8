<?xml version="1.0"?>
<!--
  flightrl rc-heli: the main motor, a 12S brushless outrunner of the 700 class (peak shaft
  power 5 kW). JSBSim's FGElectric delivers power = throttle x 5000 W to the rotor drivetrain;
  the governor and the motor's current (torque) limit are in the rc-heli FCS, which writes the
  throttle. See ../README.md.
-->
<electric_engine name="rc-heli 12S brushless motor">
  <power unit="WATTS"> 5000.0 </power>
</electric_engine>
