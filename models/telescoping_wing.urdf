<?xml version="1.0"?>
<!-- A wing with a telescoping tip: two flexible segments (0.6 m span, 0.3 m chord each, the outer one carried by the inner one's tip on a locked hinge) clamped at 5 deg root
     incidence on a wind-tunnel wall, gravity on, 20 m/s. The outer segment's surface covers the inner 0.4 m of
     its spar at rest and slides out over it to the spar's end, 0.2 m further, between 0.1 s and 0.6 s
     (continuous morphing: a span extension of the attachment chart, eq:sliding_attachment). -->
<robot name="telescoping_wing" xmlns:pinflex="https://pinflex.dev/schema/1">
  <pinflex:units length="m" angle="deg"/>
  <pinflex:root type="fixed"/>
  <link name="root"/>
  <link name="inner"/>
  <link name="outer"/>
  <joint name="wing_root" type="fixed">
    <parent link="root"/><child link="inner"/><origin xyz="0 0 0" rpy="0 0.0872665 0"/>
  </joint>
  <joint name="tip_mount" type="revolute">
    <parent link="inner"/><child link="outer"/><origin xyz="0 0.6 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="10"/>
  </joint>
  <pinflex:section name="spar" E="70e9" G="26e9" A="1.2e-4" Iy="4.0e-9" Iz="2.0e-8" J="1.5e-9" rho="2700"/>
  <pinflex:beam name="spar_inner" link="inner" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="inner_wing" beam="spar_inner" chordwise="4" spanwise="6" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.6" chord="0.3"/>
  </pinflex:surface>
  <pinflex:beam name="spar_outer" link="outer" section="spar" elements="6">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 0.6 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="tip" beam="spar_outer" chordwise="4" spanwise="6" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.4" chord="0.3"/>
  </pinflex:surface>
  <pinflex:joint name="tip_mount" law="locked" from="0"/>
  <pinflex:morphing surface="tip" kind="span" amount="0.2" from="0" to="1" start="0.1" duration="0.5"/>
  <pinflex:flight velocity="20 0 0" density="1.225" gravity="0 0 -9.81" symmetry="xz"/>
</robot>
