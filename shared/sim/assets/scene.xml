<!-- The tabletop every Tandem scene starts from: table (top surface at z = 0), floor, lights and the
fixed `head` camera above and behind the robot mount (the origin), looking at the workspace.
Robots, task objects and the variation (table appearance, lights) are added in code
(services/sim_env/scene.py). Shadows are off: a 64x64 render then costs about a millisecond. -->
<mujoco model="tandem_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality shadowsize="0" offsamples="0" numslices="16" numstacks="8"/>
    <global offwidth="256" offheight="256"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <map znear="0.02" zfar="20"/>
  </visual>
  <statistic extent="1.5" center="0.4 0 0"/>
  <asset>
    <material name="floor" rgba="0.32 0.34 0.37 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.75" material="floor" contype="0" conaffinity="0"/>
    <body name="table">
      <geom name="table" type="box" size="0.7 0.8 0.02" pos="0.35 0 -0.02"/>
      <geom type="box" size="0.03 0.03 0.365" pos="0.95 0.7 -0.405" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>
      <geom type="box" size="0.03 0.03 0.365" pos="0.95 -0.7 -0.405" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>
    </body>
    <light name="key" pos="0.4 0 1.6" dir="0 0 -1" directional="true" diffuse="0.7 0.7 0.7" specular="0.1 0.1 0.1"/>
    <camera name="head" pos="-0.05 0 0.9" xyaxes="0 -1 0 0.8783 0 0.4782" fovy="35"/>
  </worldbody>
</mujoco>
