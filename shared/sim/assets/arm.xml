<!-- One 7-DoF arm with a parallel gripper and a wrist camera, written for Tandem.

Frames: the base sits at the origin on the mounting surface, joints all zero = arm straight up.
The tool centre point site `tcp` is between the finger pads; its +z axis is the approach direction
and the fingers close along its y axis. The wrist camera `wrist` looks along +z of the hand.
Scenes attach this file once per arm with a name prefix (`right/`, `left/`).
Collision: arm links are visual only (contype 0); palm and fingers collide with the world and objects
(contype 2, conaffinity 1) but never with each other.
-->
<mujoco model="arm">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="arm">
      <joint damping="2" armature="0.1"/>
      <geom contype="0" conaffinity="0" density="400" rgba="0.82 0.83 0.86 1"/>
      <position kp="800" kv="80" inheritrange="1" forcerange="-150 150"/>
      <default class="wrist">
        <joint damping="1" armature="0.05"/>
        <position kp="300" kv="25" inheritrange="1" forcerange="-40 40"/>
      </default>
      <default class="pad">
        <geom contype="2" conaffinity="1" condim="4" friction="1.5 0.05 0.002" solref="0.01 1"
              density="300" rgba="0.2 0.2 0.22 1"/>
      </default>
      <default class="finger">
        <joint type="slide" range="0 0.045" damping="10" armature="0.2"/>
        <position kp="300" kv="10" ctrlrange="0 0.045" forcerange="-12 12"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="base" childclass="arm">
      <geom name="base" type="cylinder" size="0.08 0.05" pos="0 0 0.05" rgba="0.25 0.26 0.3 1"/>
      <body name="link1" pos="0 0 0.1" gravcomp="1">
        <joint name="j1" axis="0 0 1" range="-2.9 2.9"/>
        <geom type="cylinder" size="0.055 0.075" pos="0 0 0.075"/>
        <body name="link2" pos="0 0 0.15" gravcomp="1">
          <joint name="j2" axis="0 1 0" range="-2.0 2.0"/>
          <geom type="sphere" size="0.06" rgba="0.25 0.26 0.3 1"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.045"/>
          <body name="link3" pos="0 0 0.2" gravcomp="1">
            <joint name="j3" axis="0 0 1" range="-2.9 2.9"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.042"/>
            <body name="link4" pos="0 0 0.2" gravcomp="1">
              <joint name="j4" axis="0 1 0" range="-0.2 2.9"/>
              <geom type="sphere" size="0.052" rgba="0.25 0.26 0.3 1"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.19" size="0.038"/>
              <body name="link5" pos="0 0 0.19" gravcomp="1">
                <joint name="j5" axis="0 0 1" range="-2.9 2.9"/>
                <geom type="capsule" fromto="0 0 0 0 0 0.19" size="0.035"/>
                <body name="link6" pos="0 0 0.19" gravcomp="1">
                  <joint name="j6" axis="0 1 0" range="-0.5 3.0" class="wrist"/>
                  <geom type="sphere" size="0.042" rgba="0.25 0.26 0.3 1"/>
                  <body name="hand" pos="0 0 0.0" gravcomp="1">
                    <joint name="j7" axis="0 0 1" range="-5.5 5.5" class="wrist"/>
                    <geom type="cylinder" size="0.035 0.01" pos="0 0 0.01"/>
                    <geom name="palm" class="pad" type="box" size="0.022 0.055 0.02" pos="0 0 0.04"
                          rgba="0.3 0.32 0.36 1"/>
                    <geom type="box" size="0.004 0.012 0.003" pos="0.024 0 0.05" rgba="0.9 0.5 0.1 1"/>
                    <camera name="wrist" pos="-0.06 0 0.03" xyaxes="0 -1 0 -0.96 0 0.28" fovy="80"/>
                    <site name="tcp" pos="0 0 0.105" size="0.006" rgba="1 0 0 0" group="4"/>
                    <body name="finger_a" pos="0 0 0.06" gravcomp="1">
                      <joint name="finger_a" class="finger" axis="0 1 0"/>
                      <geom name="pad_a" class="pad" type="box" size="0.012 0.006 0.028" pos="0 0.006 0.032"/>
                    </body>
                    <body name="finger_b" pos="0 0 0.06" gravcomp="1">
                      <joint name="finger_b" class="finger" axis="0 -1 0"/>
                      <geom name="pad_b" class="pad" type="box" size="0.012 0.006 0.028" pos="0 -0.006 0.032"/>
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
    <position name="j1" joint="j1" class="arm"/>
    <position name="j2" joint="j2" class="arm"/>
    <position name="j3" joint="j3" class="arm"/>
    <position name="j4" joint="j4" class="arm"/>
    <position name="j5" joint="j5" class="arm"/>
    <position name="j6" joint="j6" class="wrist"/>
    <position name="j7" joint="j7" class="wrist"/>
    <position name="finger_a" joint="finger_a" class="finger"/>
    <position name="finger_b" joint="finger_b" class="finger"/>
  </actuator>
</mujoco>
