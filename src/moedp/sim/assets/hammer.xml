<?xml version="1.0" encoding="utf-8"?>
<!-- A hammer lying on its side (moedp's own model). Frame: the handle runs along +x towards the
     head, +z up; the origin is on the handle's axis, 4 cm short of the head: a top-down grasp there
     (fingers closing across the handle) is near the balance point, and the open fingers
     (3.6 cm wide) stay clear of the head's face and claw.
     The head and the rubber butt cap are 4 cm thick and the handle is centred between them, so
     the hammer lies flat and the handle stands 8 mm off the table for the fingertips.
     Length 0.16 m, head 0.11 m across, mass 0.22 kg. -->
<mujoco model="hammer">
  <asset>
    <material name="hammer_wood" rgba="0.72 0.5 0.28 1" specular="0.2" shininess="0.1"/>
    <material name="hammer_steel" rgba="0.55 0.57 0.62 1" specular="0.9" shininess="0.7"/>
    <material name="hammer_rubber" rgba="0.12 0.12 0.12 1" specular="0.1" shininess="0.1"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="handle" type="box" pos="-0.02 0 0" size="0.06 0.012 0.011" material="hammer_wood" group="0" density="600" friction="1.5 0.005 0.0001"/>
        <geom name="head" type="box" pos="0.055 0 0" size="0.015 0.035 0.02" material="hammer_steel" group="0" density="1500"/>
        <geom name="face" type="cylinder" pos="0.055 0.043 0" quat="0.70711 0.70711 0 0" size="0.018 0.008" material="hammer_steel" group="0" density="1500"/>
        <geom name="claw" type="box" pos="0.055 -0.045 0" size="0.01 0.012 0.014" material="hammer_steel" group="0" density="1500"/>
        <geom name="butt" type="cylinder" pos="-0.085 0 0" quat="0.70711 0 0.70711 0" size="0.02 0.005" material="hammer_rubber" group="0" density="1200" friction="1.5 0.005 0.0001"/>
        <site name="head_site" pos="0.055 0 0" size="0.005" rgba="0 1 0 0"/>
      </body>
      <site name="bottom_site" pos="0 0 -0.02" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.02" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.11 0.11 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
