<?xml version="1.0" encoding="utf-8"?>
<!-- A cooking pot with two side handles (moedp's own model). Frame: origin at the centre of the
     pot's bottom face, +z up; the handles stick out along local +x and -x.
     The pot is a 12-sided ring of 5 mm plates (inner radius 0.05 m, outer 0.055 m, 6 cm tall) on a
     6 mm disc. Each handle is a flat bar 5.5 cm long (radially), 3 cm wide and 1.6 cm thick,
     4.8 cm above the bottom: a top-down Panda grasp closes the fingers across it (tangentially)
     3 cm out from the wall, where the fingers stay clear of the pot and of what is inside it.
     The handles' rubber grip (condim 4, torsional friction) lets the pinch hold the pot level
     although the pot hangs 8.5 cm to the side of the fingers. Mass 0.17 kg. -->
<mujoco model="pot">
  <asset>
    <material name="pot_steel" rgba="0.62 0.64 0.68 1" specular="0.8" shininess="0.6"/>
    <material name="pot_grip" rgba="0.1 0.1 0.1 1" specular="0.1" shininess="0.1"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="floor" type="cylinder" pos="0 0 0.003" size="0.055 0.003" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall0" type="box" pos="0.05250 0.00000 0.0330" quat="1.00000 0 0 0.00000" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall1" type="box" pos="0.04547 0.02625 0.0330" quat="0.96593 0 0 0.25882" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall2" type="box" pos="0.02625 0.04547 0.0330" quat="0.86603 0 0 0.50000" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall3" type="box" pos="0.00000 0.05250 0.0330" quat="0.70711 0 0 0.70711" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall4" type="box" pos="-0.02625 0.04547 0.0330" quat="0.50000 0 0 0.86603" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall5" type="box" pos="-0.04547 0.02625 0.0330" quat="0.25882 0 0 0.96593" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall6" type="box" pos="-0.05250 0.00000 0.0330" quat="0.00000 0 0 1.00000" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall7" type="box" pos="-0.04547 -0.02625 0.0330" quat="-0.25882 0 0 0.96593" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall8" type="box" pos="-0.02625 -0.04547 0.0330" quat="-0.50000 0 0 0.86603" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall9" type="box" pos="-0.00000 -0.05250 0.0330" quat="-0.70711 0 0 0.70711" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall10" type="box" pos="0.02625 -0.04547 0.0330" quat="-0.86603 0 0 0.50000" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="wall11" type="box" pos="0.04547 -0.02625 0.0330" quat="-0.96593 0 0 0.25882" size="0.0025 0.01457 0.0270" material="pot_steel" group="0" density="900" friction="1.2 0.005 0.0001"/>
        <geom name="handle_pos" type="box" pos="0.0775 0 0.048" size="0.0275 0.015 0.008" material="pot_grip" group="0" density="900" condim="4" friction="1.5 0.02 0.0001"/>
        <geom name="handle_neg" type="box" pos="-0.0775 0 0.048" size="0.0275 0.015 0.008" material="pot_grip" group="0" density="900" condim="4" friction="1.5 0.02 0.0001"/>
        <site name="rim" pos="0 0 0.06" size="0.005" rgba="0 1 0 0"/>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.06" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.105 0.105 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
