<?xml version="1.0"?>
<!-- The same folding wing on a free-flying root with a rigid fuselage (4 kg). -->
<robot name="folding_wing_free" xmlns:pinflex="https://pinflex.dev/schema/1">
  <pinflex:units length="m" angle="deg"/>
  <pinflex:root type="free"/>
  <link name="fuselage">
    <inertial><origin xyz="-0.2 0 0"/><mass value="4.0"/>
      <inertia ixx="0.02" iyy="0.3" izz="0.3" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="-0.2 -0.07 0" rpy="0 0 0"/><geometry><box size="1.0 0.14 0.14"/></geometry>
      <material name="fuselage_grey"><color rgba="0.55 0.58 0.62 1"/></material></visual>
  </link>
  <link name="segment1"/>
  <link name="segment2"/>
  <link name="segment3"/>
  <joint name="wing_root" type="fixed">
    <parent link="fuselage"/><child link="segment1"/><origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="fold1" type="revolute">
    <parent link="segment1"/><child link="segment2"/><origin xyz="0 0.6 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <joint name="fold2" type="revolute">
    <parent link="segment2"/><child link="segment3"/><origin xyz="0 0.6 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <pinflex:section name="spar" E="70e9" G="26e9" A="1.2e-4" Iy="4.0e-10" Iz="2.0e-8" J="1.5e-9" rho="2700"/>
  <pinflex:beam name="spar1" link="segment1" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="wing1" beam="spar1" chordwise="4" spanwise="6" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>

  <pinflex:beam name="spar2" link="segment2" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="wing2" beam="spar2" chordwise="4" spanwise="6" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>

  <pinflex:beam name="spar3" link="segment3" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="wing3" beam="spar3" chordwise="4" spanwise="6" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>
  <pinflex:joint name="fold1" law="prescribed" from="0" to="60" start="0" duration="1"/>
  <pinflex:joint name="fold2" law="prescribed" from="0" to="60" start="0" duration="1"/>
  <pinflex:flight velocity="20 0 0" density="1.225" gravity="0 0 0"/>
</robot>
