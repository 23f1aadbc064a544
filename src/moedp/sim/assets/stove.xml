<?xml version="1.0" encoding="utf-8"?>
<!-- A tabletop stove with one hob and a rocker switch (moedp's own model). Frame: origin at the
     centre of the stove's bottom face, +z up; the switch is at the front (local -x).
     Body 0.16 (x) x 0.15 (y), 3 cm tall with the hob. The hob (a dark plate 12 cm across) is
     centred 2 cm behind the middle, where a pot stands; the switch sits 6 cm in front of the
     middle, 1.5 cm clear of a pot on the hob.
     The switch is a rocker on the hinge "switch" (axis local -x): pressing its red +y half down
     turns the stove on (qpos +0.25 rad), pressing its black -y half down turns it off
     (qpos -0.25 rad). It is drawn in its off pose and ref="-0.25", so a reset leaves it off.
     Friction loss keeps it where it was last pushed: the joint value is the on/off state
     (positive = on) and goes into the policy's object observation. -->
<mujoco model="stove">
  <asset>
    <material name="stove_enamel" rgba="0.92 0.92 0.9 1" specular="0.4" shininess="0.4"/>
    <material name="stove_hob" rgba="0.12 0.12 0.13 1" specular="0.6" shininess="0.6"/>
    <material name="stove_ring" rgba="0.7 0.15 0.1 1" specular="0.3" shininess="0.3"/>
    <material name="switch_on" rgba="0.85 0.1 0.1 1" specular="0.3" shininess="0.3"/>
    <material name="switch_off" rgba="0.08 0.08 0.08 1" specular="0.3" shininess="0.3"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="base" type="box" pos="0 0 0.015" size="0.08 0.075 0.015" material="stove_enamel" group="0" friction="1.2 0.005 0.0001"/>
        <geom name="hob" type="cylinder" pos="0.02 0 0.0302" size="0.06 0.0003" material="stove_hob" group="1" contype="0" conaffinity="0"/>
        <!-- a red ring on the hob, drawn only -->
        <geom name="hob_ring" type="cylinder" pos="0.02 0 0.0305" size="0.04 0.0003" material="stove_ring" group="1" contype="0" conaffinity="0"/>
        <geom name="hob_centre" type="cylinder" pos="0.02 0 0.0307" size="0.033 0.0003" material="stove_hob" group="1" contype="0" conaffinity="0"/>
        <geom name="switch_housing" type="box" pos="-0.06 0 0.033" size="0.014 0.026 0.004" material="switch_off" group="0"/>
        <!-- rocker: drawn tilted by 0.25 rad about +x (its +y end up), i.e. off -->
        <body name="rocker" pos="-0.06 0 0.047" quat="0.99220 0.12467 0 0">
          <joint name="switch" type="hinge" axis="-1 0 0" ref="-0.25" range="-0.25 0.25" limited="true"
                 damping="0.01" frictionloss="0.006" armature="0.0002"/>
          <geom name="rocker_on" type="box" pos="0 0.011 0" size="0.011 0.011 0.004" material="switch_on" group="0" density="1000"/>
          <geom name="rocker_off" type="box" pos="0 -0.011 0" size="0.011 0.011 0.004" material="switch_off" group="0" density="1000"/>
        </body>
        <site name="hob_site" pos="0.02 0 0.03" size="0.005" rgba="0 1 0 0"/>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.03" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.11 0.11 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
