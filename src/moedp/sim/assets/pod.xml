<?xml version="1.0" encoding="utf-8"?>
<!-- A coffee pod (moedp's own model): a cylinder 3.6 cm across and 3 cm tall with a foil lid.
     Frame: origin at its centre, +z up. A top-down grasp from any heading closes on its side.
     About 0.015 kg. -->
<mujoco model="pod">
  <asset>
    <material name="pod_body" rgba="0.45 0.25 0.1 1" specular="0.5" shininess="0.5"/>
    <material name="pod_foil" rgba="0.85 0.75 0.35 1" specular="0.9" shininess="0.8"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="cup" type="cylinder" pos="0 0 -0.001" size="0.018 0.014" material="pod_body" group="0" density="500" friction="1.5 0.005 0.0001"/>
        <geom name="foil" type="cylinder" pos="0 0 0.014" size="0.0185 0.001" material="pod_foil" group="0" density="500" friction="1.5 0.005 0.0001"/>
      </body>
      <site name="bottom_site" pos="0 0 -0.015" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.015" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.0185 0 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
