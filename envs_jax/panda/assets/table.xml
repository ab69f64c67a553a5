<!--
  panda-gym's table (1.1 x 0.7 m, top at z = 0, centre x = -0.3), physics options tuned for MJX speed:
  8 ms steps x 5 = one 0.04 s control period, implicitfast (joint damping implicit), Newton with few
  iterations, pyramidal cones, condim 3. The collision surface is the plane z = 0 (cheap plane-box
  contacts); the box is visual only.
-->
<mujoco model="table">
  <option timestep="0.008" iterations="4" ls_iterations="6" integrator="implicitfast" cone="pyramidal"
          solver="Newton">
    <flag eulerdamp="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480" azimuth="140" elevation="-25"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.28 0.32" rgb2="0.2 0.22 0.26" width="256"
             height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" pos="0 0 -0.4" size="2 2 0.1" material="grid" contype="0" conaffinity="0"/>
    <geom name="table_visual" type="box" pos="-0.3 0 -0.2" size="0.55 0.35 0.2" rgba="0.75 0.72 0.68 1"
          contype="0" conaffinity="0"/>
    <geom name="table" type="plane" pos="-0.3 0 0" size="0.55 0.35 0.01" rgba="0.75 0.72 0.68 0" contype="6"
          conaffinity="0" condim="3"/>
  </worldbody>
</mujoco>
