<!-- Ratchet task (ratchet paper sec. IV-A/B): ratchet resting in a tool holder, bolt platform with a tightenable nut,
     both hands. The grasp weld starts inactive (data.eq_active[0] = 0); the handle collides with the holder, the fingers
     and the table. Tightening (atgjax/sim/ratchet.py, dimensions in atgjax/sim/scenes.py): the nut `bolt_nut` turns on
     the hinge `bolt_turn` about the bolt axis (+ = clockwise seen from above = tightening) against a breakaway
     frictionloss, driven only through 6 spring-loaded lugs that the socket's ring capsules catch; the lugs' slide axes
     lean 15 deg (upwards) towards the tightening direction, so a counter-clockwise stroke pushes them down and over
     (a ratchet). -->
<mujoco model="ratchet_task">
  <include file="robot.xml"/>
  <default>
    <default class="nut_lug">
      <joint type="slide" range="-0.00973 0" stiffness="20" springref="0.005" damping="0.05" armature="0.002" solreflimit="0.01 1" solimplimit="0.95 0.99 0.001"/>
      <geom type="capsule" fromto="0 0 0.0004 0 0 0.0076" size="0.0004" mass="0.001" contype="0" conaffinity="4" group="3" rgba="0 0 0 0"/>
    </default>
  </default>
  <asset>
    <texture name="tex_handle" type="2d" builtin="checker" rgb1="0.08 0.08 0.08" rgb2="0.45 0.45 0.45" width="64" height="64"/>
    <material name="ratchet_handle" texture="tex_handle" texrepeat="50 50" texuniform="true"/>
    <material name="ratchet_head" rgba="0.85 0.1 0.08 1"/>
    <material name="socket" rgba="0.78 0.8 0.84 1"/>
    <texture name="tex_plate" type="2d" builtin="checker" rgb1="0.15 0.3 0.75" rgb2="0.9 0.9 0.95" width="64" height="64"/>
    <material name="bolt_plate" texture="tex_plate" texrepeat="25 25" texuniform="true"/>
    <material name="bolt" rgba="0.9 0.75 0.15 1"/>
    <material name="holder" rgba="0.15 0.6 0.25 1"/>
  </asset>
  <worldbody>
    <geom name="table_plane" class="collide_support" type="plane" pos="0 0 0.75" size="1 1 0.1"/>
    <!-- Tool holder (mocap): base 8 x 6 x 4.5 cm (the socket clears the table), two posts with a 3.2 cm gap around the handle. -->
    <body name="tool_holder" pos="0.5 -0.2 0.75" mocap="true">
      <geom name="holder_base" type="box" pos="0 0 0.0225" size="0.04 0.03 0.0225" material="holder" contype="0" conaffinity="1"/>
      <geom name="holder_post_l" type="box" pos="0 0.021 0.06" size="0.03 0.005 0.015" material="holder" contype="0" conaffinity="1"/>
      <geom name="holder_post_r" type="box" pos="0 -0.021 0.06" size="0.03 0.005 0.015" material="holder" contype="0" conaffinity="1"/>
    </body>
    <!-- Bolt platform (mocap: its pose lives in data.mocap_pos, so a batch of worlds can offset it): 12 x 12 cm plate,
         10 mm thick; bolt = vertical capsule of radius 6 mm whose top is 30 mm above the platform origin (20 mm above the
         plate), fixed to the platform; an invisible collision box of the plate's size under the socket's ring. -->
    <body name="bolt_platform" pos="0.62 -0.05 0.75" mocap="true">
      <geom name="bolt_plate" type="box" pos="0 0 0.005" size="0.06 0.06 0.005" material="bolt_plate"/>
      <geom name="plate_collide" type="box" pos="0 0 0.005" size="0.06 0.06 0.005" contype="0" conaffinity="4" group="3" rgba="0 0 0 0"/>
      <geom name="bolt" type="capsule" fromto="0 0 0.010 0 0 0.024" size="0.006" material="bolt" contype="0" conaffinity="1"/>
      <site name="bolt_top" pos="0 0 0.030" size="0.004"/>
      <site name="bolt_base" pos="0 0 0.010" size="0.004"/>
      <!-- Nut at the plate top, turning about the bolt axis: breakaway torque (frictionloss) 0.06 N m, damping
           0.01 N m s/rad; armature 0.01 kg m^2 keeps the frictionloss constraint from chattering at dt = 5 ms.
           Lugs (collision only, touching only the socket's ring capsules: conaffinity 4): vertical capsules of radius
           0.4 mm standing 8 mm above the plate top on the ring's circle (radius 11.5 mm), at azimuths 30 + 70 k deg, so
           that their phases modulo the ring's 60 deg period are 10 deg apart (one catches within ~10 deg of any seated
           socket angle). Each slides along an axis tilted 15 deg from vertical, its top leaning clockwise (towards
           the tightening direction), held at its upper limit by a spring (20 N/m, 5 mm preload = 0.1 N; stiff limits
           because the lug is light). Pressed down by a ring capsule's end when the socket seats, a lug pops up into
           the next gap between ring capsules when the socket turns; a ring capsule moving clockwise pushes it into
           its limit (the nut turns), one moving counter-clockwise pushes it down its tilted axis (it retracts, the
           nut stays). -->
      <body name="bolt_nut" pos="0 0 0.010">
        <joint name="bolt_turn" type="hinge" axis="0 0 -1" frictionloss="0.06" damping="0.01" armature="0.01"/>
        <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
        <body name="bolt_lug0" pos="0.009959 0.005750 0">
          <joint name="bolt_lug0_slide" class="nut_lug" axis="0.129410 -0.224144 0.965926"/>
          <geom name="bolt_lug0" class="nut_lug"/>
        </body>
        <body name="bolt_lug1" pos="-0.001997 0.011325 0">
          <joint name="bolt_lug1_slide" class="nut_lug" axis="0.254887 0.044943 0.965926"/>
          <geom name="bolt_lug1" class="nut_lug"/>
        </body>
        <body name="bolt_lug2" pos="-0.011325 0.001997 0">
          <joint name="bolt_lug2_slide" class="nut_lug" axis="0.044943 0.254887 0.965926"/>
          <geom name="bolt_lug2" class="nut_lug"/>
        </body>
        <body name="bolt_lug3" pos="-0.005750 -0.009959 0">
          <joint name="bolt_lug3_slide" class="nut_lug" axis="-0.224144 0.129410 0.965926"/>
          <geom name="bolt_lug3" class="nut_lug"/>
        </body>
        <body name="bolt_lug4" pos="0.007392 -0.008810 0">
          <joint name="bolt_lug4_slide" class="nut_lug" axis="-0.198267 -0.166366 0.965926"/>
          <geom name="bolt_lug4" class="nut_lug"/>
        </body>
        <body name="bolt_lug5" pos="0.010806 0.003933 0">
          <joint name="bolt_lug5_slide" class="nut_lug" axis="0.088521 -0.243210 0.965926"/>
          <geom name="bolt_lug5" class="nut_lug"/>
        </body>
      </body>
    </body>
    <!-- Ratchet: origin = grip point on the handle; handle along +x, head + socket at x = 0.13 m, socket pointing -z.
         Socket: 6 collision capsules (r = 4.5 mm) on a ring of radius 11.5 mm -> inner radius 7.0 mm. -->
    <body name="ratchet" pos="0.5 -0.2 0.802">
      <freejoint name="ratchet_free"/>
      <geom name="ratchet_handle" type="box" pos="0.03 0 0" size="0.075 0.012 0.007" material="ratchet_handle" density="2000" contype="1" conaffinity="2"/>
      <geom name="ratchet_head" type="box" pos="0.13 0 0" size="0.025 0.022 0.01" material="ratchet_head" density="2000"/>
      <geom name="ratchet_socket" type="capsule" fromto="0.13 0 -0.012 0.13 0 -0.034" size="0.0125" material="socket" density="2000"/>
      <geom name="socket_ring0" class="collide_object" contype="5" type="capsule" fromto="0.14150 0.00000 -0.018 0.14150 0.00000 -0.042" size="0.0045"/>
      <geom name="socket_ring1" class="collide_object" contype="5" type="capsule" fromto="0.13575 0.00996 -0.018 0.13575 0.00996 -0.042" size="0.0045"/>
      <geom name="socket_ring2" class="collide_object" contype="5" type="capsule" fromto="0.12425 0.00996 -0.018 0.12425 0.00996 -0.042" size="0.0045"/>
      <geom name="socket_ring3" class="collide_object" contype="5" type="capsule" fromto="0.11850 0.00000 -0.018 0.11850 0.00000 -0.042" size="0.0045"/>
      <geom name="socket_ring4" class="collide_object" contype="5" type="capsule" fromto="0.12425 -0.00996 -0.018 0.12425 -0.00996 -0.042" size="0.0045"/>
      <geom name="socket_ring5" class="collide_object" contype="5" type="capsule" fromto="0.13575 -0.00996 -0.018 0.13575 -0.00996 -0.042" size="0.0045"/>
      <geom name="socket_cap" class="collide_object" type="sphere" pos="0.13 0 -0.016" size="0.005"/>
      <site name="ratchet_grip" pos="0 0 0" size="0.004"/>
      <site name="ratchet_head" pos="0.13 0 0" size="0.004"/>
      <site name="socket_center" pos="0.13 0 -0.03" size="0.004"/>
      <site name="socket_tip" pos="0.13 0 -0.0465" size="0.004"/>
    </body>
  </worldbody>
  <equality>
    <weld name="grasp" body1="right_palm" body2="ratchet" relpose="0 0 -0.018 1 0 0 0" solref="0.01 1" active="false"/>
  </equality>
</mujoco>
