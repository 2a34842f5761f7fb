<!--
  InvertedDoublePendulumBulletEnv-v0: a cart on a rail with two poles in a chain, as
  pybullet_envs loads it with loadMJCF (robot_pendula.InvertedDoublePendulum). Authored for dsp
  from the model as pybullet loads it (pybullet_data's mjcf/inverted_double_pendulum.xml, read
  back with getDynamicsInfo and getJointInfo); dsp-envs/tests/traces_bullet.rs checks it against
  recorded episodes (docs/environments.md).

  Bullet's MJCF importer reads only geometry, joints, contype/conaffinity, condim and friction;
  it derives each body's mass and inertia from its geoms at 1000 kg/m^3. Loaded, this gives:
  cart 10.472 kg, each pole 4.19874 kg (capsule r 0.045 from z 0 to 0.6, centre of mass at
  0.3). contype 0 on every geom: nothing collides. The hinges carry no `limited`, so they are
  continuous, and the slider is limited to +-1 m.
-->
<mujoco model="cart-pole, two poles">
  <compiler inertiafromgeom="true"/>
  <default>
    <geom contype="0" friction="1 0.1 0.1"/>
  </default>
  <worldbody>
    <!-- A plane 3 m below the rail and the rail itself: static bodies of their own, loaded
         before the robot, touching nothing. -->
    <geom name="floor" type="plane" size="40 40 40" pos="0 0 -3"/>
    <geom name="rail" type="capsule" size="0.02 1" quat="0.707 0 0.707 0"/>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-1 1"/>
      <geom name="cart" type="capsule" size="0.1 0.1" quat="0.707 0 0.707 0"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom name="cpole" type="capsule" size="0.045 0.3" fromto="0 0 0 0 0 0.6"/>
        <body name="pole2" pos="0 0 0.6">
          <!-- Relative to the first pole, at its tip. -->
          <joint name="hinge2" type="hinge" axis="0 1 0"/>
          <geom name="cpole2" type="capsule" size="0.045 0.3" fromto="0 0 0 0 0 0.6"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
