<?xml version="1.0"?>
<!-- Flexible wing with a flared hinged wingtip for gust load alleviation: a 2 m half wing (0.3 m chord) clamped at 5 deg root incidence on a wind-tunnel wall (the symmetry plane y = 0), gravity on, 25 m/s; its outer quarter (0.5 m) hangs on a free hinge whose axis is flared 15 deg from the free stream (its leading-edge end outboard), so folding up lowers the tip's incidence; the hinge stops at -20 and +80 deg (the URDF limit). A one-minus-cosine gust (gradient 4 m, 1.5 m/s) reaches the leading edge at 0.1 s. The load-alleviation study is pinflex verify gust. -->
<robot name="hinged_wingtip" xmlns:pinflex="https://pinflex.dev/schema/1">
  <pinflex:units length="m" angle="deg"/>
  <pinflex:root type="fixed"/>
  <link name="root"/>
  <link name="inner"/>
  <link name="tip"/>
  <joint name="wing_root" type="fixed">
    <parent link="root"/><child link="inner"/><origin xyz="0 0 0" rpy="0 0.0872665 0"/>
  </joint>
  <!-- the hinge line passes through the quarter chord of the inner wing's tip section -->
  <joint name="hinge" type="revolute">
    <parent link="inner"/><child link="tip"/><origin xyz="0.075 1.5 0" rpy="0 0 0"/>
    <axis xyz="0.9659258 -0.2588190 0"/>
    <limit lower="-0.3490659" upper="1.3962634" effort="100" velocity="20"/>
  </joint>
  <pinflex:section name="spar" E="70e9" G="26e9" A="3.7e-4" Iy="1.3e-8" Iz="1.5e-7" J="1.2e-8" rho="2700"/>
  <pinflex:beam name="inner_spar" link="inner" section="spar" elements="8">
    <pinflex:point xyz="0.075 0 0"/>
    <pinflex:point xyz="0.075 1.5 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="inner_wing" beam="inner_spar" chordwise="4" spanwise="12" x_ref="0.25">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="1.5" chord="0.3"/>
  </pinflex:surface>
  <pinflex:beam name="tip_spar" link="tip" section="spar" elements="6">
    <pinflex:point xyz="0 0 0"/>
    <pinflex:point xyz="0 0.5 0"/>
    <pinflex:reduction route="H2" retained="2" torsion="1" statics="tip"/>
  </pinflex:beam>
  <pinflex:surface name="tip_wing" beam="tip_spar" chordwise="4" spanwise="4" x_ref="0.25" origin="-0.075 0 0">
    <pinflex:station y="0" chord="0.3"/>
    <pinflex:station y="0.5" chord="0.3"/>
  </pinflex:surface>
  <pinflex:joint name="hinge" law="free" from="0" stop_stiffness="50" stop_damping="0.5"/>
  <pinflex:flight velocity="25 0 0" density="1.225" gravity="0 0 -9.81" symmetry="xz"/>
  <pinflex:gust kind="one-minus-cosine" velocity="1.5" length="4" start="0.1"/>
</robot>
