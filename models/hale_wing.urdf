<?xml version="1.0"?>
<!-- The Patil-Hodges-Cesnik HALE wing: semispan 16 m, chord 1 m, EI_flap 2e4, EI_chord 4e6, GJ 1e4 N m^2,
     0.75 kg/m, 0.1 kg m (torsional inertia per length); axial and shear stiffness taken as effectively rigid.
     Clamped at 2 deg root incidence, one half of a symmetric wing (the symmetry plane y = 0), at 25 m/s and
     20 km (density 0.0889 kg/m^3), gravity on. -->
<robot name="hale_wing" xmlns:pinflex="https://pinflex.dev/schema/1">
  <pinflex:units length="m" angle="deg"/>
  <pinflex:root type="fixed"/>
  <link name="root"/>
  <link name="wing"/>
  <joint name="wing_root" type="fixed">
    <parent link="root"/><child link="wing"/><origin xyz="0 0 0" rpy="0 0.0349066 0"/>
  </joint>
  <pinflex:section name="hale" EA="1e8" GAy="1e7" GAz="1e7" GJ="1e4" EIy="2e4" EIz="4e6" m="0.75" Ixx="0.1" Iyy="0.005" Izz="0.095"/>
  <pinflex:beam name="spar" link="wing" section="hale" elements="16">
    <pinflex:point xyz="0.5 0 0"/>
    <pinflex:point xyz="0.5 16 0"/>
    <pinflex:reduction route="H2" retained="3" torsion="2" chordwise="1"/>
  </pinflex:beam>
  <pinflex:surface name="wing" beam="spar" chordwise="6" spanwise="16" x_ref="0.5">
    <pinflex:station y="0" chord="1"/>
    <pinflex:station y="16" chord="1"/>
  </pinflex:surface>
  <pinflex:flight velocity="25 0 0" density="0.0889" gravity="0 0 -9.81" symmetry="xz"/>
</robot>
