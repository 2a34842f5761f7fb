<!--
  HopperBulletEnv-v0: a planar one-legged hopper, as pybullet_envs loads it with loadMJCF
  (robot_locomotors.Hopper). Authored for dsp from the model as pybullet loads it (pybullet_data's
  mjcf/hopper.xml, read back with getDynamicsInfo and getJointInfo); dsp-envs/tests/traces_bullet.rs
  checks it against recorded episodes (docs/environments.md).

  Coordinates are world coordinates: the bodies have no pos, and each joint sits where its
  body's capsule meets the parent's. Bullet's MJCF importer reads only geometry, joints,
  contype/conaffinity, condim and friction; it derives each body's mass and inertia from its
  geoms at 1000 kg/m^3. Loaded, this gives: torso 3.66519 kg, thigh 4.05789 kg, leg 2.78136 kg,
  foot 5.31557 kg, lateral friction 0.8 on each of them. Hinge ranges are in degrees.
-->
<mujoco model="hopper">
  <compiler angle="degree" inertiafromgeom="true"/>
  <default>
    <joint limited="true"/>
    <geom contype="1" conaffinity="1" condim="1" friction="0.8 0.1 0.1"/>
  </default>
  <worldbody>
    <body name="torso">
      <!-- The planar root: slide in x, slide in z, turn about y. pybullet_envs disables the
           motors of joints whose names start with "ignore". -->
      <joint name="ignore1" type="slide" axis="1 0 0" limited="false"/>
      <joint name="ignore2" type="slide" axis="0 0 1" limited="false"/>
      <joint name="ignore3" type="hinge" axis="0 1 0" limited="false"/>
      <geom name="torso_geom" type="capsule" size="0.05" fromto="0 0 1.45 0 0 1.05"/>
      <body name="thigh">
        <joint name="thigh_joint" type="hinge" axis="0 -1 0" pos="0 0 1.05" range="-150 0"/>
        <geom name="thigh_geom" type="capsule" size="0.05" fromto="0 0 1.05 0 0 0.6"/>
        <body name="leg">
          <joint name="leg_joint" type="hinge" axis="0 -1 0" pos="0 0 0.6" range="-150 0"/>
          <geom name="leg_geom" type="capsule" size="0.04" fromto="0 0 0.6 0 0 0.1"/>
          <body name="foot">
            <joint name="foot_joint" type="hinge" axis="0 -1 0" pos="0 0 0.1" range="-45 45"/>
            <geom name="foot_geom" type="capsule" size="0.06" fromto="-0.13 0 0.1 0.26 0 0.1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
