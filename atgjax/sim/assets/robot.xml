<!-- Shared part of every atgjax scene: a table and a torso with two floating hands standing in for
     Robonaut-2 (see atgjax/sim/scenes.py for the documented dimensions and simplifications).
     World frame: z up, the robot faces +x; table top at z = 0.75 m. -->
<mujoco>
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" iterations="4" ls_iterations="6" integrator="implicitfast" cone="pyramidal"/>
  <visual><global offwidth="640" offheight="640"/><quality shadowsize="0"/></visual>

  <default>
    <!-- Everything is visual only unless a class below turns contacts on (few contact pairs = cheap physics). -->
    <geom contype="0" conaffinity="0" density="1000" condim="3" friction="0.6 0.005 0.0001" solref="0.01 1"/>
    <joint damping="0" armature="0.005"/>
    <site group="4"/>
    <default class="collide_support"><geom contype="0" conaffinity="1" group="3" rgba="0 0 0 0"/></default>
    <default class="collide_object"><geom contype="1" conaffinity="0" group="3" rgba="0 0 0 0"/></default>
    <default class="collide_finger"><geom contype="2" conaffinity="0"/></default>
    <default class="slide"><joint type="slide"/><position kp="10000" kv="200" ctrlrange="-0.6 0.6"/></default>
    <default class="hinge"><joint type="hinge" armature="0.02"/><position kp="200" kv="8" ctrlrange="-1.6 1.6"/></default>
    <default class="finger"><joint type="hinge" range="-0.2 1.4" armature="0.001" damping="0.02"/>
      <position kp="2" kv="0.05" ctrlrange="-0.2 1.4"/></default>
  </default>

  <asset>
    <texture name="tex_table" type="2d" builtin="checker" rgb1="0.62 0.52 0.38" rgb2="0.45 0.36 0.25" width="64" height="64"/>
    <material name="table" texture="tex_table" texrepeat="5 5" texuniform="true"/>
    <texture name="tex_torso" type="2d" builtin="checker" rgb1="0.85 0.85 0.88" rgb2="0.55 0.55 0.6" width="64" height="64"/>
    <material name="torso" texture="tex_torso" texrepeat="4 4" texuniform="true"/>
    <material name="palm_r" rgba="0.95 0.75 0.2 1"/>
    <material name="palm_l" rgba="0.2 0.75 0.95 1"/>
    <material name="finger" rgba="0.3 0.3 0.32 1"/>
    <material name="fingertip" rgba="0.9 0.9 0.9 1"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" pos="0.3 0.2 2.5" dir="0.25 0.15 -1" diffuse="0.8 0.8 0.8" ambient="0.3 0.3 0.3" castshadow="false"/>
    <!-- head RGB-D camera (fixed): at (0.05, 0, 1.50) looking at (0.55, -0.12, 0.78) -->
    <camera name="head_rgbd" pos="0.05 0 1.5" xyaxes="-0.2334 -0.9724 0 0.7913 -0.1899 0.5812" fovy="40"/>
    <!-- top-down camera over the bolt platform's nominal position -->
    <camera name="overhead" pos="0.6 -0.15 1.35" xyaxes="0 -1 0 1 0 0" fovy="40"/>

    <geom name="table" type="box" pos="0.65 0 0.725" size="0.35 0.6 0.025" material="table"/>
    <body name="torso" pos="0 0 0">
      <geom name="torso" type="box" pos="-0.08 0 1.15" size="0.1 0.22 0.3" material="torso"/>
      <geom name="head" type="ellipsoid" pos="-0.07 0 1.55" size="0.08 0.1 0.12" rgba="0.75 0.7 0.55 1"/>
      <site name="body" pos="0 0 1.15" size="0.01"/>
      <site name="right_shoulder" pos="0 -0.25 1.25" size="0.02"/>
      <site name="left_shoulder" pos="0 0.25 1.25" size="0.02"/>
    </body>

    <!-- Right hand: floating base with 3 slide + 3 hinge joints (the arm), palm frame at the body origin. -->
    <body name="right_hand" pos="0.45 -0.15 0.9" gravcomp="1">
      <inertial pos="0 0 0" mass="0.2" diaginertia="1e-4 1e-4 1e-4"/>
      <joint name="rh_x" class="slide" axis="1 0 0"/>
      <joint name="rh_y" class="slide" axis="0 1 0"/>
      <joint name="rh_z" class="slide" axis="0 0 1"/>
      <joint name="rh_rx" class="hinge" axis="1 0 0"/>
      <joint name="rh_ry" class="hinge" axis="0 1 0"/>
      <joint name="rh_rz" class="hinge" axis="0 0 1"/>
      <body name="right_palm" gravcomp="1">
        <site name="right_wrist" pos="0 0 0" size="0.005"/>
        <site name="right_palm" pos="0 0 -0.01" size="0.005"/>
        <geom name="right_palm" type="box" size="0.045 0.035 0.01" material="palm_r"/>
        <geom name="right_forearm" type="capsule" fromto="-0.045 0 0.005 -0.2 0 0.06" size="0.025" material="palm_r"/>
        <body name="right_index" pos="0.025 0.03 -0.01" gravcomp="1">
          <joint name="rh_index" class="finger" axis="-1 0 0"/>
          <geom name="right_index" type="capsule" fromto="0 0 0 0 0 -0.05" size="0.007" material="finger" class="collide_finger"/>
          <site name="right_index_tip" pos="0 0 -0.057" size="0.004" rgba="1 1 1 1"/>
        </body>
        <body name="right_middle" pos="-0.015 0.03 -0.01" gravcomp="1">
          <joint name="rh_middle" class="finger" axis="-1 0 0"/>
          <geom name="right_middle" type="capsule" fromto="0 0 0 0 0 -0.05" size="0.007" material="finger" class="collide_finger"/>
          <site name="right_middle_tip" pos="0 0 -0.057" size="0.004" rgba="1 1 1 1"/>
        </body>
        <body name="right_thumb" pos="0.005 -0.03 -0.01" gravcomp="1">
          <joint name="rh_thumb" class="finger" axis="1 0 0"/>
          <geom name="right_thumb" type="capsule" fromto="0 0 0 0 0 -0.045" size="0.008" material="fingertip" class="collide_finger"/>
          <site name="right_thumb_tip" pos="0 0 -0.053" size="0.004" rgba="1 1 1 1"/>
        </body>
      </body>
    </body>

    <body name="left_hand" pos="0.45 0.25 0.9" gravcomp="1">
      <inertial pos="0 0 0" mass="0.2" diaginertia="1e-4 1e-4 1e-4"/>
      <joint name="lh_x" class="slide" axis="1 0 0"/>
      <joint name="lh_y" class="slide" axis="0 1 0"/>
      <joint name="lh_z" class="slide" axis="0 0 1"/>
      <joint name="lh_rx" class="hinge" axis="1 0 0"/>
      <joint name="lh_ry" class="hinge" axis="0 1 0"/>
      <joint name="lh_rz" class="hinge" axis="0 0 1"/>
      <body name="left_palm" gravcomp="1">
        <site name="left_wrist" pos="0 0 0" size="0.005"/>
        <site name="left_palm" pos="0 0 -0.01" size="0.005"/>
        <geom name="left_palm" type="box" size="0.045 0.035 0.01" material="palm_l"/>
        <geom name="left_forearm" type="capsule" fromto="-0.045 0 0.005 -0.2 0 0.06" size="0.025" material="palm_l"/>
        <body name="left_index" pos="0.025 -0.03 -0.01" gravcomp="1">
          <joint name="lh_index" class="finger" axis="1 0 0"/>
          <geom name="left_index" type="capsule" fromto="0 0 0 0 0 -0.05" size="0.007" material="finger" class="collide_finger"/>
          <site name="left_index_tip" pos="0 0 -0.057" size="0.004" rgba="1 1 1 1"/>
        </body>
        <body name="left_middle" pos="-0.015 -0.03 -0.01" gravcomp="1">
          <joint name="lh_middle" class="finger" axis="1 0 0"/>
          <geom name="left_middle" type="capsule" fromto="0 0 0 0 0 -0.05" size="0.007" material="finger" class="collide_finger"/>
          <site name="left_middle_tip" pos="0 0 -0.057" size="0.004" rgba="1 1 1 1"/>
        </body>
        <body name="left_thumb" pos="0.005 0.03 -0.01" gravcomp="1">
          <joint name="lh_thumb" class="finger" axis="-1 0 0"/>
          <geom name="left_thumb" type="capsule" fromto="0 0 0 0 0 -0.045" size="0.008" material="fingertip" class="collide_finger"/>
          <site name="left_thumb_tip" pos="0 0 -0.053" size="0.004" rgba="1 1 1 1"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="rh_x" joint="rh_x" class="slide"/>
    <position name="rh_y" joint="rh_y" class="slide"/>
    <position name="rh_z" joint="rh_z" class="slide"/>
    <position name="rh_rx" joint="rh_rx" class="hinge"/>
    <position name="rh_ry" joint="rh_ry" class="hinge"/>
    <position name="rh_rz" joint="rh_rz" class="hinge"/>
    <position name="rh_index" joint="rh_index" class="finger"/>
    <position name="rh_middle" joint="rh_middle" class="finger"/>
    <position name="rh_thumb" joint="rh_thumb" class="finger"/>
    <position name="lh_x" joint="lh_x" class="slide"/>
    <position name="lh_y" joint="lh_y" class="slide"/>
    <position name="lh_z" joint="lh_z" class="slide"/>
    <position name="lh_rx" joint="lh_rx" class="hinge"/>
    <position name="lh_ry" joint="lh_ry" class="hinge"/>
    <position name="lh_rz" joint="lh_rz" class="hinge"/>
    <position name="lh_index" joint="lh_index" class="finger"/>
    <position name="lh_middle" joint="lh_middle" class="finger"/>
    <position name="lh_thumb" joint="lh_thumb" class="finger"/>
  </actuator>

  <sensor>
    <force name="right_wrist_force" site="right_wrist"/>
    <torque name="right_wrist_torque" site="right_wrist"/>
    <force name="left_wrist_force" site="left_wrist"/>
    <torque name="left_wrist_torque" site="left_wrist"/>
  </sensor>
</mujoco>
