<?xml version="1.0" encoding="utf-8"?>
<!-- A one-drawer cabinet that sits on the table (moedp's own model).
     Frame: origin at the centre of the cabinet's bottom face, +z up, the drawer front faces -x.
     The drawer slides out along -x on the joint "slide" (qpos = metres open, 0 = closed).
     The drawer's geoms keep a few millimetres of clearance from the cabinet, so the joint alone
     carries the drawer and no contact fights the slide.
     Sizes: cabinet 0.26 x 0.28 x 0.12 m; drawer interior 0.233 (x) x 0.238 (y) x 0.059 (z) m,
     room under the cabinet top 0.089 m; opened by q, the front q - 0.003 m of the drawer is
     uncovered, so the hammer (0.16 x 0.11 m) or the mug fits in from above once it is open ~0.18 m. -->
<mujoco model="drawer">
  <asset>
    <material name="wood_dark" rgba="0.55 0.38 0.22 1" specular="0.2" shininess="0.1"/>
    <material name="wood_light" rgba="0.76 0.6 0.42 1" specular="0.2" shininess="0.1"/>
    <material name="knob_metal" rgba="0.75 0.75 0.78 1" specular="0.8" shininess="0.6"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <!-- cabinet: five 1 cm plates, open at the front (x = -0.13) -->
        <geom name="shell_bottom" type="box" pos="0 0 0.005" size="0.13 0.14 0.005" material="wood_dark" group="0"/>
        <geom name="shell_top" type="box" pos="0 0 0.115" size="0.13 0.14 0.005" material="wood_dark" group="0"/>
        <geom name="shell_left" type="box" pos="0 0.135 0.06" size="0.13 0.005 0.05" material="wood_dark" group="0"/>
        <geom name="shell_right" type="box" pos="0 -0.135 0.06" size="0.13 0.005 0.05" material="wood_dark" group="0"/>
        <geom name="shell_back" type="box" pos="0.125 0 0.06" size="0.005 0.13 0.05" material="wood_dark" group="0"/>
        <body name="drawer" pos="0 0 0">
          <!-- damping + frictionloss: the drawer stays where it is left and does not drift when
               brushed, yet the gripper moves it easily (a few newtons). Stiff limits
               (solreflimit) keep a slammed drawer from sinking through its stops. -->
          <joint name="slide" type="slide" axis="-1 0 0" range="0 0.22" limited="true"
                 damping="6" frictionloss="1.5" armature="0.05"
                 solreflimit="0.004 1" solimplimit="0.95 0.99 0.001"/>
          <geom name="tray_front" type="box" pos="-0.139 0 0.06" size="0.006 0.14 0.048" material="wood_light" group="0" density="500"/>
          <geom name="tray_bottom" type="box" pos="-0.0115 0 0.017" size="0.1215 0.125 0.004" material="wood_light" group="0" density="500"/>
          <geom name="tray_back" type="box" pos="0.105 0 0.0505" size="0.005 0.125 0.0295" material="wood_light" group="0" density="500"/>
          <geom name="tray_left" type="box" pos="-0.0115 0.122 0.0505" size="0.1215 0.003 0.0295" material="wood_light" group="0" density="500"/>
          <geom name="tray_right" type="box" pos="-0.0115 -0.122 0.0505" size="0.1215 0.003 0.0295" material="wood_light" group="0" density="500"/>
          <!-- knob: a flat-sided stem along -x with a wider cap at its end. A top-down Panda grasp
               (fingers closing along y) pinches the stem, both pads flat on its sides; the cap
               stops the fingers sliding off when pulling. -->
          <geom name="knob_stem" type="box" pos="-0.175 0 0.06" size="0.03 0.01 0.015" material="knob_metal" group="0" friction="2 0.005 0.0001" density="500"/>
          <geom name="knob_cap" type="box" pos="-0.21 0 0.06" size="0.005 0.025 0.018" material="knob_metal" group="0" density="500"/>
          <site name="handle" pos="-0.185 0 0.06" size="0.006" rgba="0 0 1 0"/>
          <!-- centre of the drawer floor and of its front inner edge (for predicates and the expert) -->
          <site name="interior" pos="-0.0165 0 0.021" size="0.006" rgba="0 1 0 0"/>
          <site name="interior_front" pos="-0.133 0 0.021" size="0.006" rgba="0 1 0 0"/>
        </body>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.12" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.19 0.19 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
