<!-- PandaPush2 scene: two 4 cm cubes (blue = object1, orange = object2) and their goal markers. -->
<mujoco model="panda_push2">
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <worldbody>
    <body name="object1" pos="0 0.1 0.02">
      <freejoint name="object1"/>
      <geom name="object1" type="box" size="0.02 0.02 0.02" mass="1" rgba="0.1 0.5 0.9 1" contype="1"
            conaffinity="3" condim="3" friction="0.6 0.005 0.0001"/>
    </body>
    <body name="object2" pos="0 -0.1 0.02">
      <freejoint name="object2"/>
      <geom name="object2" type="box" size="0.02 0.02 0.02" mass="1" rgba="0.95 0.55 0.1 1" contype="1"
            conaffinity="3" condim="3" friction="0.6 0.005 0.0001"/>
    </body>
    <body name="target1" mocap="true" pos="0.1 0.1 0.02">
      <geom type="box" size="0.02 0.02 0.02" rgba="0.1 0.5 0.9 0.3" contype="0" conaffinity="0"/>
    </body>
    <body name="target2" mocap="true" pos="0.1 -0.1 0.02">
      <geom type="box" size="0.02 0.02 0.02" rgba="0.95 0.55 0.1 0.3" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
