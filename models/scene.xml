<!--
  Panda poking scene for jaxpoke.

  World frame: robot base (link0 origin) at the origin, the robot facing +x,
  z up. The table top is the plane z = 0 and the robot base stands on it
  (the real Panda is bolted to the table top, so base height = table height).
  The robot comes from panda.xml through <include> (only this file includes).

  Object: Box 1 of the paper's Table I, 0.21 kg, 0.237 x 0.199 x 0.102 m, a free
  body resting on the table in front of the robot. Box-table friction 0.3
  (the paper's wood/cardboard mu_d is about 0.28-0.3; MuJoCo uses the max of
  the two geoms' coefficients, so both are 0.3).
  Elliptic friction cones (pyramidal cones are anisotropic, physics.md sec. 1).
-->
<mujoco model="panda_poke_scene">
  <compiler angle="radian" autolimits="true"/>
  <option cone="elliptic" timestep="0.001" integrator="implicitfast"/>

  <include file="panda.xml"/>

  <worldbody>
    <light pos="0.5 0 2.0" dir="0 0 -1" directional="true"/>
    <geom name="table" type="plane" size="2 2 0.05" pos="0 0 0" rgba="0.75 0.6 0.45 1"
          friction="0.3 0.005 0.0001" contype="1" conaffinity="1"/>
    <body name="box" pos="0.55 0 0.051">
      <freejoint name="box_free"/>
      <geom name="box_geom" type="box" size="0.1185 0.0995 0.051" mass="0.21"
            friction="0.3 0.005 0.0001" contype="1" conaffinity="1" rgba="0.8 0.6 0.3 1"/>
    </body>
  </worldbody>
</mujoco>
