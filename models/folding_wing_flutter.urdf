<?xml version="1.0"?>
<!-- The three-segment folding wing of models/folding_wing.urdf built as an aeroelastic model that can flutter: the same
     segments (0.6 m span, 0.3 m chord) and fold joints on a spar at 35% chord with the section's mass centre at 45% chord
     (0.6 kg/m with skin and ballast; radius of gyration 0.08 m about the mass centre, so Ixx = 0.6 (0.03^2 + 0.08^2)
     = 0.00438 kg m about the spar), EI 280 N m^2 flap (the main job's spar), 1400 chordwise, GJ 150 N m^2; axial and
     shear stiffness effectively rigid. Clamped at zero incidence on a wind-tunnel wall (the symmetry plane y = 0), gravity
     on; strip theory about the undeformed wing: flutter 44.0 m/s (102.7 rad/s) with the folds at 0, divergence 57.45 m/s.
     Each segment's route keeps the static responses to in-plane tip loads (statics="tip+in-plane"): folded, a
     segment takes its outboard neighbour's torsion moment partly as in-plane bending, and without them the route's
     flutter speed at 15 deg of fold was 40.1 m/s against full order's 20.4 m/s.
     Its fold-angle stability map (flutter and divergence against the outer fold) is in the README. -->
<robot name="folding_wing_flutter" xmlns:pinflex="https://pinflex.dev/schema/1">
  <pinflex:units length="m" angle="deg"/>
  <pinflex:root type="fixed"/>
  <link name="root"/>
  <link name="segment1"/>
  <link name="segment2"/>
  <link name="segment3"/>
  <joint name="wing_root" type="fixed">
    <parent link="root"/><child link="segment1"/><origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="fold1" type="revolute">
    <parent link="segment1"/><child link="segment2"/><origin xyz="0 0.6 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <joint name="fold2" type="revolute">
    <parent link="segment2"/><child link="segment3"/><origin xyz="0 0.6 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <pinflex:section name="spar" EA="8.4e6" GAy="3e6" GAz="3e6" GJ="150" EIy="280" EIz="1400" m="0.6"
                   Ixx="0.00438" Iyy="1e-5" Izz="0.00437" mass_centre="-0.03 0"/>
  <pinflex:beam name="spar1" link="segment1" section="spar" elements="6">
    <pinflex:point xyz="0.105 0 0"/>
    <pinflex:point xyz="0.105 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip+in-plane"/>
  </pinflex:beam>
  <pinflex:surface name="wing1" beam="spar1" chordwise="4" spanwise="6" x_ref="0.35">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>

  <pinflex:beam name="spar2" link="segment2" section="spar" elements="6">
    <pinflex:point xyz="0.105 0 0"/>
    <pinflex:point xyz="0.105 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip+in-plane"/>
  </pinflex:beam>
  <pinflex:surface name="wing2" beam="spar2" chordwise="4" spanwise="6" x_ref="0.35">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>

  <pinflex:beam name="spar3" link="segment3" section="spar" elements="6">
    <pinflex:point xyz="0.105 0 0"/>
    <pinflex:point xyz="0.105 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip+in-plane"/>
  </pinflex:beam>
  <pinflex:surface name="wing3" beam="spar3" chordwise="4" spanwise="6" x_ref="0.35">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>
  <pinflex:joint name="fold1" law="prescribed" from="0" to="60" start="0" duration="1"/>
  <pinflex:joint name="fold2" law="prescribed" from="0" to="60" start="0" duration="1"/>
  <pinflex:flight velocity="20 0 0" density="1.225" gravity="0 0 -9.81" symmetry="xz"/>
</robot>
