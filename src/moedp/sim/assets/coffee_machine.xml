<?xml version="1.0" encoding="utf-8"?>
<!-- A pod coffee machine (moedp's own model). Frame: origin on the table at the middle of the
     column's front face, +z up, the front faces -x.
     - drip tray: a 1.2 cm plate in front of the column (x -0.11..0, y +-0.07), where the mug goes;
     - column: 12 x 14 x 18 cm; a short spout sticks out of its front above the tray;
     - pod holder: a square cup on top of the column, 6.2 x 6.2 cm inside, 3.5 cm deep, its floor
       the column top (z 0.18), open upwards;
     - lid: a plate over the holder on a vertical hinge at the holder's back corner on the +y side, joint
       "lid_hinge" (qpos = radians open, 0 = closed .. 1.75). Opening (clockwise seen from above)
       swings it towards +y, uncovering the holder; a vertical post near its free corner is the handle, pinched
       from above. The lid clears the holder walls by 2 mm and, as the machine's child, never
       collides with it, so only the hinge's damping and friction act: it stays where it is left.
     Sizes leave the Panda's hand (about 20 cm along the finger axis, 3.7 cm from the grip site to the
     palm) room: the mug is pinched across y on the tray and the pod comes from above. -->
<mujoco model="coffee_machine">
  <asset>
    <material name="machine_body" rgba="0.18 0.18 0.2 1" specular="0.4" shininess="0.4"/>
    <material name="machine_trim" rgba="0.7 0.7 0.72 1" specular="0.8" shininess="0.6"/>
    <material name="machine_lid" rgba="0.8 0.15 0.12 1" specular="0.5" shininess="0.5"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="tray" type="box" pos="-0.055 0 0.006" size="0.055 0.07 0.006" material="machine_trim" group="0" friction="1.2 0.005 0.0001"/>
        <geom name="column" type="box" pos="0.06 0 0.09" size="0.06 0.07 0.09" material="machine_body" group="0"/>
        <geom name="spout" type="box" pos="-0.008 0 0.15" size="0.008 0.012 0.01" material="machine_trim" group="0"/>
        <geom name="holder_xneg" type="box" pos="0.0165 0 0.1975" size="0.0025 0.036 0.0175" material="machine_trim" group="0"/>
        <geom name="holder_xpos" type="box" pos="0.0835 0 0.1975" size="0.0025 0.036 0.0175" material="machine_trim" group="0"/>
        <geom name="holder_yneg" type="box" pos="0.05 -0.0335 0.1975" size="0.031 0.0025 0.0175" material="machine_trim" group="0"/>
        <geom name="holder_ypos" type="box" pos="0.05 0.0335 0.1975" size="0.031 0.0025 0.0175" material="machine_trim" group="0"/>
        <site name="holder" pos="0.05 0 0.18" size="0.005" rgba="0 1 0 0"/>
        <body name="lid" pos="0.086 0.036 0.217">
          <joint name="lid_hinge" type="hinge" axis="0 0 -1" range="0 1.75" limited="true"
                 damping="0.02" frictionloss="0.01" armature="0.002"
                 solreflimit="0.004 1" solimplimit="0.95 0.99 0.001"/>
          <geom name="lid_plate" type="box" pos="-0.036 -0.036 0.003" size="0.038 0.038 0.003" material="machine_lid" group="0" density="500"/>
          <geom name="lid_barrel" type="cylinder" pos="0 0 0.003" size="0.005 0.005" material="machine_trim" group="0" density="500"/>
          <geom name="lid_post" type="cylinder" pos="-0.066 -0.036 0.021" size="0.008 0.015" material="machine_trim" group="0" density="500" friction="2 0.005 0.0001"/>
        </body>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.253" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.13 0 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
