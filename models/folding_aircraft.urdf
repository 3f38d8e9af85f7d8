<?xml version="1.0"?>
<!-- A folding-wing aircraft at full configuration: two wings of three flexible segments each (0.6 m span,
     0.3 m chord, 5 deg incidence, the main job's wing on either side of a 0.14 m wide fuselage), the
     fuselage as a flat lifting body (1.2 m long, 2 deg incidence) and a horizontal tail (0.6 m span,
     0.2 m chord, 0.65 m behind the wing's trailing edge and 0.08 m above it), 1,632 panels, clamped at
     the fuselage (a sting in the wind tunnel), gravity on. The four folds move from 0 to 60 deg in 1 s at
     20 m/s from the static equilibrium. The air flows along +x. -->
<robot name="folding_aircraft" xmlns:pinflex="https://pinflex.dev/schema/1">
  <pinflex:units length="m" angle="deg"/>
  <pinflex:root type="fixed"/>
  <link name="fuselage"/>
  <link name="body"/>
  <link name="tail"/>
  <link name="right1"/>
  <link name="right2"/>
  <link name="right3"/>
  <link name="left1"/>
  <link name="left2"/>
  <link name="left3"/>
  <joint name="wing_root_right" type="fixed">
    <parent link="fuselage"/><child link="right1"/><origin xyz="0 0.07 0" rpy="0 0.0872665 0"/>
  </joint>
  <!-- the left wing is the right one turned half a turn about the flight direction (a proper rotation:
       its surface normal points down, which the lattice allows); its fold axes point aft so that
       positive fold angles fold it up like the right one -->
  <joint name="wing_root_left" type="fixed">
    <parent link="fuselage"/><child link="left1"/><origin xyz="0 -0.07 0" rpy="3.14159265358979 0.0872665 0"/>
  </joint>
  <joint name="fold1_right" type="revolute">
    <parent link="right1"/><child link="right2"/><origin xyz="0 0.6 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <joint name="fold2_right" type="revolute">
    <parent link="right2"/><child link="right3"/><origin xyz="0 0.6 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <joint name="fold1_left" type="revolute">
    <parent link="left1"/><child link="left2"/><origin xyz="0 0.6 0" rpy="0 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <joint name="fold2_left" type="revolute">
    <parent link="left2"/><child link="left3"/><origin xyz="0 0.6 0" rpy="0 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <joint name="body_mount" type="fixed">
    <parent link="fuselage"/><child link="body"/><origin xyz="-0.3 -0.07 0" rpy="0 0.0349066 0"/>
  </joint>
  <joint name="tail_mount" type="fixed">
    <parent link="fuselage"/><child link="tail"/><origin xyz="1.0 -0.3 0.08" rpy="0 0 0"/>
  </joint>

  <pinflex:section name="spar" E="70e9" G="26e9" A="1.2e-4" Iy="4.0e-9" Iz="2.0e-8" J="1.5e-9" rho="2700"/>
  <pinflex:section name="stiff" E="70e9" G="26e9" A="6.0e-4" Iy="2.0e-7" Iz="2.0e-7" J="3.0e-7" rho="2700"/>
  <pinflex:beam name="spar_right1" link="right1" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="wing_right1" beam="spar_right1" chordwise="8" spanwise="28" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>
  <pinflex:beam name="spar_right2" link="right2" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="wing_right2" beam="spar_right2" chordwise="8" spanwise="28" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>
  <pinflex:beam name="spar_right3" link="right3" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="wing_right3" beam="spar_right3" chordwise="8" spanwise="28" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>
  <pinflex:beam name="spar_left1" link="left1" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="wing_left1" beam="spar_left1" chordwise="8" spanwise="28" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>
  <pinflex:beam name="spar_left2" link="left2" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="wing_left2" beam="spar_left2" chordwise="8" spanwise="28" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>
  <pinflex:beam name="spar_left3" link="left3" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="wing_left3" beam="spar_left3" chordwise="8" spanwise="28" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>

  <pinflex:beam name="body_beam" link="body" section="stiff" elements="2">
    <pinflex:point xyz="0 0 0"/>
    <pinflex:point xyz="0 0.14 0"/>
    <pinflex:reduction route="linear" retained="1" torsion="1"/>
  </pinflex:beam>
  <pinflex:surface name="fuselage" beam="body_beam" chordwise="24" spanwise="4" x_ref="0.0">
    <pinflex:station y="0" chord="1.2"/>
    <pinflex:station y="0.14" chord="1.2"/>
  </pinflex:surface>
  <pinflex:beam name="tail_beam" link="tail" section="stiff" elements="4">
    <pinflex:point xyz="0 0 0"/>
    <pinflex:point xyz="0 0.6 0"/>
    <pinflex:reduction route="linear" retained="1" torsion="1"/>
  </pinflex:beam>
  <pinflex:surface name="tail" beam="tail_beam" chordwise="8" spanwise="24" x_ref="0.25">
    <pinflex:station y="0" chord="0.2"/>
    <pinflex:station y="0.6" chord="0.2"/>
  </pinflex:surface>
  <pinflex:joint name="fold1_right" law="prescribed" from="0" to="60" start="0" duration="1"/>
  <pinflex:joint name="fold2_right" law="prescribed" from="0" to="60" start="0" duration="1"/>
  <pinflex:joint name="fold1_left" law="prescribed" from="0" to="60" start="0" duration="1"/>
  <pinflex:joint name="fold2_left" law="prescribed" from="0" to="60" start="0" duration="1"/>
  <pinflex:flight velocity="20 0 0" density="1.225" gravity="0 0 -9.81"/>
</robot>
