<?xml version="1.0" encoding="utf-8"?>
<!-- A toy duck built from primitives (moedp's own model). Frame: origin at the centre of its
     bottom face, +x towards the beak, +z up. The body is a 6 x 4.4 x 3.6 cm box (flat sides,
     so a top-down grasp across it, fingers closing along y, holds it like a cube); the head
     sits on the front of the body, the beak points along +x, a small tail at the back.
     About 0.035 kg. -->
<mujoco model="duck">
  <asset>
    <material name="duck_yellow" rgba="0.98 0.82 0.1 1" specular="0.4" shininess="0.4"/>
    <material name="duck_orange" rgba="0.95 0.45 0.05 1" specular="0.3" shininess="0.3"/>
    <material name="duck_eye" rgba="0.05 0.05 0.05 1" specular="0.6" shininess="0.6"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="body" type="box" pos="0 0 0.018" size="0.03 0.022 0.018" material="duck_yellow" group="0" density="300" friction="1.5 0.005 0.0001"/>
        <geom name="head" type="sphere" pos="0.016 0 0.046" size="0.015" material="duck_yellow" group="0" density="300" friction="1.5 0.005 0.0001"/>
        <geom name="beak" type="box" pos="0.035 0 0.044" size="0.009 0.008 0.004" material="duck_orange" group="0" density="300" friction="1.5 0.005 0.0001"/>
        <geom name="tail" type="box" pos="-0.033 0 0.03" size="0.006 0.012 0.006" quat="0.9659 0 -0.2588 0" material="duck_yellow" group="0" density="300" friction="1.5 0.005 0.0001"/>
        <geom name="eye_left" type="sphere" pos="0.026 0.0095 0.052" size="0.003" material="duck_eye" group="0" density="300"/>
        <geom name="eye_right" type="sphere" pos="0.026 -0.0095 0.052" size="0.003" material="duck_eye" group="0" density="300"/>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.061" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.045 0 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
