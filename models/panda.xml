<!--
  Franka Emika Panda with a poking tool, written for jaxpoke.

  Numbers (not geometry) come from Franka's franka_description URDF (Apache-2.0),
  as shipped in example-robot-data 6.0.0, robots/panda_description/urdf/panda.urdf:
  joint origins (the DH parameters of Franka's docs: d1 = 0.333, d3 = 0.316,
  a4 = 0.0825, a5 = -0.0825, d5 = 0.384, a7 = 0.088, flange d = 0.107) and the
  link inertials (mass, CoM, full inertia tensor in the link frame).
  URDF rpy = (+-pi/2, 0, 0) origins are written as quaternions (w x y z).

  Limits (Franka's published control parameters, physics.md sec. 5):
  joint ranges below; torque limits as motor ctrlrange; velocity limits in
  <custom> numeric "dq_max" (MuJoCo has no joint velocity limit), also
  jaxpoke.robot.model.DQ_MAX.

  Modelling choices:
  - damping, armature and frictionloss are 0: the URDF carries no rotor inertia,
    and pinocchio's crba then equals MuJoCo's qM exactly (tested to 1e-8).
  - The hand and fingers are replaced by a poking tool on the flange (body "tool",
    0.107 m above the link7 origin along its z): a mount capsule, a rod capsule
    along the flange z axis and a spherical tip of radius 0.015 m whose centre,
    site "tool_tip", is 0.170 m from the flange (0.277 m from the link7 origin).
    Tool mass 0.30 kg (a 3D-printed tool with a sensor; assumed, not published).
  - Collision geoms are primitives only. Robot geoms use contype=2 conaffinity=1:
    they never collide with each other (no self-collision model) but collide with
    anything that has contype 1 (table, objects).
  - Only the first worldbody body tree is used by pinocchio.buildModelFromMJCF;
    there is no <include> in this file on purpose.
-->
<mujoco model="panda_poker">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="panda">
      <joint limited="true" damping="0" armature="0" frictionloss="0" axis="0 0 1"/>
      <geom type="capsule" contype="2" conaffinity="1" group="3" rgba="0.9 0.9 0.9 1"
            density="0" condim="3"/>
      <motor ctrllimited="true"/>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda">
      <inertial pos="-0.041018 -0.00014 0.049974" mass="0.629769"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-07 0.00015 8.2299e-06"/>
      <geom name="link0_col" fromto="-0.06 0 0.06 0 0 0.14" size="0.07"/>
      <body name="link1" pos="0 0 0.333">
        <inertial pos="0.003875 0.002081 -0.04762" mass="4.970684"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom name="link1_col" fromto="0 0 -0.17 0 0 -0.02" size="0.06"/>
        <body name="link2" quat="0.7071067811865476 -0.7071067811865476 0 0">
          <inertial pos="-0.003141 -0.02872 0.003495" mass="0.646926"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_col" fromto="0 0 0 0 -0.2 0" size="0.06"/>
          <body name="link3" pos="0 -0.316 0" quat="0.7071067811865476 0.7071067811865476 0 0">
            <inertial pos="0.027518 0.039252 -0.066502" mass="3.228604"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom name="link3_col" fromto="0 0 -0.11 0 0 -0.03" size="0.06"/>
            <geom name="link3_elbow_col" fromto="0.02 0 0 0.0825 0 0" size="0.055"/>
            <body name="link4" pos="0.0825 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
              <inertial pos="-0.05317 0.104419 0.027454" mass="3.587895"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_col" fromto="0 0 0 -0.0825 0.09 0" size="0.055"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.7071067811865476 -0.7071067811865476 0 0">
                <inertial pos="-0.011953 0.041065 -0.038437" mass="1.225946"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" range="-2.8973 2.8973"/>
                <geom name="link5_col" fromto="0 0 -0.26 0 0 -0.12" size="0.055"/>
                <geom name="link5_wrist_col" fromto="0 0.08 -0.12 0 0.08 -0.02" size="0.04"/>
                <body name="link6" quat="0.7071067811865476 0.7071067811865476 0 0">
                  <inertial pos="0.060149 -0.014117 -0.010517" mass="1.666555"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_col" fromto="0 0 -0.02 0.088 0 -0.02" size="0.05"/>
                  <body name="link7" pos="0.088 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
                    <inertial pos="0.010517 -0.004252 0.061597" mass="0.735522"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7" range="-2.8973 2.8973"/>
                    <geom name="link7_col" fromto="0 0 0 0 0 0.08" size="0.045"/>
                    <body name="tool" pos="0 0 0.107">
                      <!-- Poking tool, axisymmetric about the flange z axis. -->
                      <inertial pos="0 0 0.05" mass="0.30" diaginertia="0.0009 0.0009 0.0002"/>
                      <geom name="tool_mount_col" fromto="0 0 0 0 0 0.03" size="0.03"/>
                      <geom name="tool_rod_col" fromto="0 0 0.03 0 0 0.17" size="0.01"
                            rgba="0.2 0.4 0.9 1"/>
                      <geom name="tool_tip_col" type="sphere" pos="0 0 0.17" size="0.015"
                            rgba="0.9 0.2 0.2 1" friction="0.1 0.005 0.0001"/>
                      <site name="tool_tip" pos="0 0 0.17" size="0.005"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="joint1" joint="joint1" class="panda" ctrlrange="-87 87"/>
    <motor name="joint2" joint="joint2" class="panda" ctrlrange="-87 87"/>
    <motor name="joint3" joint="joint3" class="panda" ctrlrange="-87 87"/>
    <motor name="joint4" joint="joint4" class="panda" ctrlrange="-87 87"/>
    <motor name="joint5" joint="joint5" class="panda" ctrlrange="-12 12"/>
    <motor name="joint6" joint="joint6" class="panda" ctrlrange="-12 12"/>
    <motor name="joint7" joint="joint7" class="panda" ctrlrange="-12 12"/>
  </actuator>

  <custom>
    <!-- Joint velocity limits [rad/s]; MuJoCo does not enforce these. -->
    <numeric name="dq_max" data="2.175 2.175 2.175 2.175 2.61 2.61 2.61"/>
  </custom>

  <keyframe>
    <!-- "ready" pose: tool pointing down above the table. -->
    <key name="home" qpos="0 -0.785398 0 -2.356194 0 1.570796 0.785398"/>
  </keyframe>
</mujoco>
