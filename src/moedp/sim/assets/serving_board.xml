<?xml version="1.0" encoding="utf-8"?>
<!-- A round wooden serving board, the serving region of the Kitchen task (moedp's own model).
     Frame: origin at the centre of its bottom face, +z up. 16 cm across, 1.2 cm thick. -->
<mujoco model="serving_board">
  <asset>
    <material name="board_wood" rgba="0.8 0.62 0.4 1" specular="0.2" shininess="0.1"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="board" type="cylinder" pos="0 0 0.006" size="0.08 0.006" material="board_wood" group="0" friction="1.2 0.005 0.0001"/>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.012" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.08 0.08 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
