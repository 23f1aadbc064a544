<?xml version="1.0" encoding="utf-8"?>
<!-- A mug with a handle (moedp's own model). Frame: origin at the centre of the mug's bottom face.
     The cup is a 12-sided ring of 6 mm plates (outer radius 0.036 m, height 0.07 m) on a
     disc; the handle is a capsule loop on the +x side. Plate k is centred at heading k * 30 deg,
     so a top-down Panda grasp pinching a plate at the rim (one finger inside the cup, one
     outside) closes on a flat wall; plate 0 carries the handle. Mass 0.09 kg. -->
<mujoco model="mug">
  <asset>
    <material name="mug_glaze" rgba="0.85 0.2 0.15 1" specular="0.5" shininess="0.5"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="base" type="cylinder" pos="0 0 0.004" size="0.036 0.004" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall0" type="box" pos="0.03300 0.00000 0.0390" quat="1.00000 0 0 0.00000" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall1" type="box" pos="0.02858 0.01650 0.0390" quat="0.96593 0 0 0.25882" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall2" type="box" pos="0.01650 0.02858 0.0390" quat="0.86603 0 0 0.50000" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall3" type="box" pos="0.00000 0.03300 0.0390" quat="0.70711 0 0 0.70711" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall4" type="box" pos="-0.01650 0.02858 0.0390" quat="0.50000 0 0 0.86603" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall5" type="box" pos="-0.02858 0.01650 0.0390" quat="0.25882 0 0 0.96593" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall6" type="box" pos="-0.03300 0.00000 0.0390" quat="0.00000 0 0 1.00000" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall7" type="box" pos="-0.02858 -0.01650 0.0390" quat="-0.25882 0 0 0.96593" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall8" type="box" pos="-0.01650 -0.02858 0.0390" quat="-0.50000 0 0 0.86603" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall9" type="box" pos="-0.00000 -0.03300 0.0390" quat="-0.70711 0 0 0.70711" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall10" type="box" pos="0.01650 -0.02858 0.0390" quat="-0.86603 0 0 0.50000" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="wall11" type="box" pos="0.02858 -0.01650 0.0390" quat="-0.96593 0 0 0.25882" size="0.0030 0.01015 0.0310" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="handle_top" type="capsule" fromto="0.035 0 0.058 0.058 0 0.058" size="0.005" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="handle_bottom" type="capsule" fromto="0.035 0 0.022 0.058 0 0.022" size="0.005" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <geom name="handle_side" type="capsule" fromto="0.058 0 0.022 0.058 0 0.058" size="0.005" material="mug_glaze" group="0" density="700" friction="1.2 0.005 0.0001"/>
        <site name="rim" pos="0 0 0.07" size="0.005" rgba="0 1 0 0"/>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.07" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.063 0.063 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
