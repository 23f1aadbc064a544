<?xml version="1.0" encoding="utf-8"?>
<!-- A strawberry built from primitives (moedp's own model). Frame: origin at the centre of its
     bottom face, +z up. The fruit is an upright cylinder (radius 1.9 cm, 3 cm tall: flat-bottomed
     so it stands, round so a top-down grasp from any heading closes on it) with a rounded
     shoulder below the green calyx and a stem on top; 5.2 cm tall in all, low enough for the
     Panda's fingers (the palm is ~3.7 cm above the grip site) to reach its middle. About 0.015 kg. -->
<mujoco model="strawberry">
  <asset>
    <material name="berry_red" rgba="0.85 0.08 0.12 1" specular="0.6" shininess="0.6"/>
    <material name="berry_green" rgba="0.15 0.6 0.15 1" specular="0.2" shininess="0.2"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="fruit" type="cylinder" pos="0 0 0.015" size="0.019 0.015" material="berry_red" group="0" density="400" friction="1.5 0.005 0.0001"/>
        <geom name="shoulder" type="sphere" pos="0 0 0.028" size="0.0175" material="berry_red" group="0" density="400" friction="1.5 0.005 0.0001"/>
        <geom name="calyx" type="cylinder" pos="0 0 0.0455" size="0.016 0.002" material="berry_green" group="0" density="400"/>
        <geom name="stem" type="cylinder" pos="0 0 0.0505" size="0.003 0.003" material="berry_green" group="0" density="400"/>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.0535" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.019 0 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
