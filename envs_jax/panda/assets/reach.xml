<!-- PandaReach scene: table, arm, a goal marker (mocap body, no collision). -->
<mujoco model="panda_reach">
  <include file="table.xml"/>
  <include file="panda.xml"/>
  <worldbody>
    <body name="target1" mocap="true" pos="0 0 0.1">
      <geom type="sphere" size="0.02" rgba="0.1 0.9 0.1 0.4" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
