<!-- Three boxes on a table plane, seen from a camera 0.42 m away looking 45 degrees down (tests of
     RANSAC, Euclidean clusters and hierarchical features). Regenerate renders with tests/_boxes_scene.py. -->
<mujoco model="boxes_scene">
  <visual><global offwidth="256" offheight="256"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="64" height="64" rgb1=".55 .5 .45" rgb2=".6 .55 .5"/>
    <material name="table" texture="grid" texrepeat="8 8"/>
    <material name="red" rgba=".85 .2 .15 1"/>
    <material name="green" rgba=".2 .7 .25 1"/>
    <material name="blue" rgba=".2 .3 .85 1"/>
  </asset>
  <worldbody>
    <light pos="0.3 -0.3 1.5" dir="-0.2 0.2 -1"/>
    <geom name="table" type="plane" size="1 1 0.01" material="table"/>
    <body name="box_red" pos="0 0 0.03"><geom name="box_red" type="box" size=".04 .03 .03" material="red"/></body>
    <body name="box_green" pos="0.12 0.06 0.02" euler="0 0 30">
      <geom name="box_green" type="box" size=".025 .025 .02" material="green"/></body>
    <body name="box_blue" pos="-0.11 -0.05 0.025" euler="0 0 -20">
      <geom name="box_blue" type="box" size=".03 .02 .025" material="blue"/></body>
    <camera name="cam" pos="0 -0.3 0.3" xyaxes="1 0 0 0 0.7071 0.7071" fovy="45"/>
  </worldbody>
</mujoco>
