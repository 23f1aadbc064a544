<?xml version="1.0" encoding="utf-8"?>
<!-- A bowl (moedp's own model). Frame: origin at the centre of its bottom face, +z up.
     The wall is a ring of 20 flat 6 mm plates (wall middle at radius 0.082 m, inner radius
     0.079 m, rim 0.056 m above the bottom) on a 6 mm disc. Plate k is centred at heading
     k * 18 deg, so a top-down Panda grasp pinching a plate at the rim (one finger inside, one
     outside, fingers closing along the radius) closes on a flat wall and can carry the bowl with
     its contents. Light plastic (about 0.08 kg) so the rim pinch holds it level. -->
<mujoco model="bowl">
  <asset>
    <material name="bowl_glaze" rgba="0.25 0.55 0.85 1" specular="0.5" shininess="0.5"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="base" type="cylinder" pos="0 0 0.003" size="0.0850 0.003" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall0" type="box" pos="0.08200 0.00000 0.0310" quat="1.00000 0 0 0.00000" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall1" type="box" pos="0.07799 0.02534 0.0310" quat="0.98769 0 0 0.15643" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall2" type="box" pos="0.06634 0.04820 0.0310" quat="0.95106 0 0 0.30902" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall3" type="box" pos="0.04820 0.06634 0.0310" quat="0.89101 0 0 0.45399" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall4" type="box" pos="0.02534 0.07799 0.0310" quat="0.80902 0 0 0.58779" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall5" type="box" pos="0.00000 0.08200 0.0310" quat="0.70711 0 0 0.70711" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall6" type="box" pos="-0.02534 0.07799 0.0310" quat="0.58779 0 0 0.80902" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall7" type="box" pos="-0.04820 0.06634 0.0310" quat="0.45399 0 0 0.89101" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall8" type="box" pos="-0.06634 0.04820 0.0310" quat="0.30902 0 0 0.95106" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall9" type="box" pos="-0.07799 0.02534 0.0310" quat="0.15643 0 0 0.98769" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall10" type="box" pos="-0.08200 0.00000 0.0310" quat="0.00000 0 0 1.00000" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall11" type="box" pos="-0.07799 -0.02534 0.0310" quat="-0.15643 0 0 0.98769" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall12" type="box" pos="-0.06634 -0.04820 0.0310" quat="-0.30902 0 0 0.95106" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall13" type="box" pos="-0.04820 -0.06634 0.0310" quat="-0.45399 0 0 0.89101" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall14" type="box" pos="-0.02534 -0.07799 0.0310" quat="-0.58779 0 0 0.80902" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall15" type="box" pos="-0.00000 -0.08200 0.0310" quat="-0.70711 0 0 0.70711" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall16" type="box" pos="0.02534 -0.07799 0.0310" quat="-0.80902 0 0 0.58779" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall17" type="box" pos="0.04820 -0.06634 0.0310" quat="-0.89101 0 0 0.45399" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall18" type="box" pos="0.06634 -0.04820 0.0310" quat="-0.95106 0 0 0.30902" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
        <geom name="wall19" type="box" pos="0.07799 -0.02534 0.0310" quat="-0.98769 0 0 0.15643" size="0.0030 0.01396 0.0250" material="bowl_glaze" group="0" density="250" friction="1.5 0.005 0.0001"/>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.056" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.085 0 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
