<!--
  Panda poking scene for MJX (jaxpoke.sim.mjx_scene), the counterpart of scene.xml.

  Same robot (panda.xml through <include>), table and Box 1 (Table I: 0.21 kg,
  0.237 x 0.199 x 0.102 m, mu_d 0.3, tool-object mu_s 0.4), but built for MJX:

  - Collisions are the two explicit <pair>s below and nothing else. The table
    and the box have contype = conaffinity = 0, and the robot geoms of
    panda.xml (contype 2, conaffinity 1) then collide with nothing: MJX
    generates contacts for every geom pair that could collide, so automatic
    filtering would have cost it 13 robot geoms x 2.
  - Pair contact parameters are those of jaxpoke.sim.free_object (condim 3,
    solref 5 ms critically damped, solimp 0.95 0.99 1 mm): a pair ignores the
    geoms' friction and solref, so per-environment mu goes into
    mjx.Model.pair_friction, not geom_friction.
  - MJX turns the box into a convex mesh whose vertices are geom_size scaled
    at run time (mjx/_src/mesh.py box), so per-environment sizes work:
    plane-box gives the 4 bottom corners as C MuJoCo's mjc_PlaneBox does,
    sphere-box is sphere_convex (1 contact).
  - Solver: Newton, few iterations (Menagerie's mjx_panda: iterations 5,
    ls_iterations 8, implicitfast, eulerdamp off). The timestep, 2 ms, is
    the largest that keeps solref's 5 ms time constant >= 2 steps (MuJoCo
    clamps it otherwise); the timestep study is in experiments/bench_mjx.py.
  - The box inertial is explicit, as free_object.object_mjcf writes it, so
    that C MuJoCo ground truth and MJX see the same body.
-->
<mujoco model="panda_poke_scene_mjx">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" cone="elliptic" integrator="implicitfast" solver="Newton"
          iterations="8" ls_iterations="8" gravity="0 0 -9.81">
    <flag eulerdamp="disable"/>
  </option>

  <include file="panda.xml"/>

  <worldbody>
    <light pos="0.5 0 2.0" dir="0 0 -1" directional="true"/>
    <geom name="table" type="plane" size="2 2 0.05" rgba="0.75 0.6 0.45 1"
          contype="0" conaffinity="0"/>
    <body name="box" pos="0.55 0 0.051">
      <freejoint name="box_free"/>
      <inertial pos="0 0 0" mass="0.21" diaginertia="0.00087521 0.00116504 0.00167598"/>
      <geom name="box_geom" type="box" size="0.1185 0.0995 0.051" contype="0" conaffinity="0"
            rgba="0.8 0.6 0.3 1"/>
    </body>
  </worldbody>

  <contact>
    <pair name="tip_box" geom1="tool_tip_col" geom2="box_geom" condim="3"
          friction="0.4 0.4 0.005 0.0001 0.0001" solref="0.005 1"
          solimp="0.95 0.99 0.001 0.5 2"/>
    <pair name="box_table" geom1="table" geom2="box_geom" condim="3"
          friction="0.3 0.3 0.005 0.0001 0.0001" solref="0.005 1"
          solimp="0.95 0.99 0.001 0.5 2"/>
  </contact>
</mujoco>
