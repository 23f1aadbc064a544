<?xml version="1.0" encoding="utf-8"?>
<!-- The target area of Duck Place Bowl Transport (moedp's own model): a 2 mm mat, 18 x 18 cm,
     welded to the table. Frame: origin at the centre of its bottom face. -->
<mujoco model="target_area">
  <asset>
    <material name="mat_green" rgba="0.3 0.75 0.35 1" specular="0.1" shininess="0.1"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="mat" type="box" pos="0 0 0.001" size="0.09 0.09 0.001" material="mat_green" group="0" friction="1.2 0.005 0.0001"/>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.002" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.09 0 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
