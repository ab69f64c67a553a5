<!--
  Franka Emika Panda, written from the published kinematics (franka_description URDF / DH:
  d1 = 0.333, d3 = 0.316, a4 = 0.0825, a5 = -0.0825, d5 = 0.384, a7 = 0.088, flange 0.107),
  joint axes (local z of each link) and limits, the published link masses
  and centres of mass. Geometry is primitive only: capsules for the links (visual only), a capsule for the
  hand and one for the closed fingers (collision with the objects only). The gripper is blocked (fingers
  welded closed, as panda-gym's Push with block_gripper=True), so the arm has exactly 7 joints / 7 dofs.
  All arm bodies are gravity compensated (the real arm's controller does the same), and each joint has a
  stiff velocity servo (implicit in implicitfast, so stable at 8 ms steps) that tracks the joint velocity
  the IK asks for over one control period (|qdot| <= 2.6 rad/s, the Panda's joint speed limit). The robot base stands at panda-gym's (-0.6, 0, 0).
  Collision bits: 1 = object, 2 = robot/table -> only object-object, object-table, object-finger/hand
  and finger-table pairs exist.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="panda">
      <joint axis="0 0 1" armature="0.1" damping="1"/>
      <geom type="capsule" contype="0" conaffinity="0" group="1" rgba="0.93 0.93 0.93 1" density="0"/>
      <velocity kv="400"/>
      <default class="wrist">
        <velocity kv="100"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" pos="-0.6 0 0" childclass="panda" gravcomp="1">
      <inertial pos="-0.041 0 0.05" mass="0.63" diaginertia="0.003 0.003 0.003"/>
      <geom fromto="0 0 0.03 0 0 0.16" size="0.065"/>
      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <inertial pos="0.003875 0.002081 -0.04762" mass="4.970684" diaginertia="0.70337 0.70661 0.0091170"/>
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom fromto="0 0 -0.17 0 0 -0.02" size="0.06"/>
        <body name="link2" quat="1 -1 0 0" gravcomp="1">
          <inertial pos="-0.003141 -0.02872 0.003495" mass="0.646926" diaginertia="0.0079620 0.02811 0.025995"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
          <geom fromto="0 0 0 0 -0.2 0" size="0.06"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0" gravcomp="1">
            <inertial pos="0.027518 0.039252 -0.066502" mass="3.228604" diaginertia="0.037242 0.036155 0.01083"/>
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom fromto="0 0 -0.12 0 0 0" size="0.06"/>
            <geom fromto="0 0 0 0.0825 0 0" size="0.055"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0" gravcomp="1">
              <inertial pos="-0.05317 0.104419 0.027454" mass="3.587895" diaginertia="0.025853 0.019552 0.028323"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom fromto="0 0 -0.06 0 0 0.06" size="0.055"/>
              <geom fromto="0 0 0 -0.0825 0.15 0" size="0.055"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0" gravcomp="1">
                <inertial pos="-0.011953 0.041065 -0.038437" mass="1.225946" diaginertia="0.035549 0.029474 0.0086278"/>
                <joint name="joint5" range="-2.8973 2.8973" class="wrist"/>
                <geom fromto="0 0 -0.25 0 0 0" size="0.05"/>
                <geom fromto="0 0.08 -0.12 0 0.08 -0.02" size="0.03"/>
                <body name="link6" quat="1 1 0 0" gravcomp="1">
                  <inertial pos="0.060149 -0.014117 -0.010517" mass="1.666555" diaginertia="0.001964 0.004354 0.0054332"/>
                  <joint name="joint6" range="-0.0175 3.7525" class="wrist"/>
                  <geom fromto="0 0 -0.04 0 0 0.04" size="0.05"/>
                  <geom fromto="0 0 0 0.088 0 0" size="0.045"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0" gravcomp="1">
                    <inertial pos="0.010517 -0.004252 0.061597" mass="0.735522" diaginertia="0.012516 0.010027 0.0048159"/>
                    <joint name="joint7" range="-2.8973 2.8973" class="wrist"/>
                    <geom fromto="0 0 -0.03 0 0 0.08" size="0.045"/>
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834" gravcomp="1">
                      <inertial pos="-0.01 0 0.03" mass="0.73" diaginertia="0.001 0.0025 0.0017"/>
                      <geom name="hand_visual" type="box" pos="0 0 0.03" size="0.025 0.1 0.025"/>
                      <geom name="finger_left" type="box" pos="0 0.01 0.084" size="0.01 0.01 0.026" rgba="0.3 0.3 0.3 1"/>
                      <geom name="finger_right" type="box" pos="0 -0.01 0.084" size="0.01 0.01 0.026" rgba="0.3 0.3 0.3 1"/>
                      <geom name="hand_col" fromto="0 -0.09 0.03 0 0.09 0.03" size="0.025" contype="2" conaffinity="0"
                            group="3" rgba="1 0 0 0.2"/>
                      <geom name="fingers_col" fromto="0 0 0.074 0 0 0.0975" size="0.0125" contype="2" conaffinity="4"
                            group="3" friction="1 0.005 0.0001" rgba="1 0 0 0.2"/>
                      <site name="ee" pos="0 0 0.105" size="0.005" rgba="0 1 0 1" group="4"/>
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
    <velocity name="a1" joint="joint1" class="panda" ctrlrange="-2.6 2.6"/>
    <velocity name="a2" joint="joint2" class="panda" ctrlrange="-2.6 2.6"/>
    <velocity name="a3" joint="joint3" class="panda" ctrlrange="-2.6 2.6"/>
    <velocity name="a4" joint="joint4" class="panda" ctrlrange="-2.6 2.6"/>
    <velocity name="a5" joint="joint5" class="wrist" ctrlrange="-2.6 2.6"/>
    <velocity name="a6" joint="joint6" class="wrist" ctrlrange="-2.6 2.6"/>
    <velocity name="a7" joint="joint7" class="wrist" ctrlrange="-2.6 2.6"/>
  </actuator>
</mujoco>
