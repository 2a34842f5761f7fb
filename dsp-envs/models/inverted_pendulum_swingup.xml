<!--
  InvertedPendulumSwingupBulletEnv-v0: a cart on a rail with one free pole, as pybullet_envs
  loads it with loadMJCF (robot_pendula.InvertedPendulumSwingup). Authored for dsp from the
  model as pybullet loads it (pybullet_data's mjcf/inverted_pendulum.xml, read back with
  getDynamicsInfo and getJointInfo); dsp-envs/tests/traces_bullet.rs checks it against recorded
  episodes (docs/environments.md).

  Bullet's MJCF importer reads only geometry, joints, contype/conaffinity, condim and friction;
  it derives each body's mass and inertia from its geoms at 1000 kg/m^3. Loaded, this gives:
  cart 10.472 kg (capsule r 0.1, half-length 0.1, along x), pole 5.01859 kg with its centre of
  mass at (0.0005, 0, 0.3). contype 0 on every geom: nothing collides.
-->
<mujoco model="cart-pole swing-up">
  <compiler inertiafromgeom="true"/>
  <default>
    <joint limited="true"/>
    <geom contype="0" friction="1 0.1 0.1"/>
  </default>
  <worldbody>
    <!-- The rail becomes a static body of its own, loaded before the robot. -->
    <geom name="rail" type="capsule" size="0.02 1" quat="0.707 0 0.707 0"/>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0" range="-1 1"/>
      <geom name="cart" type="capsule" size="0.1 0.1" quat="0.707 0 0.707 0"/>
      <body name="pole">
        <!-- Unlimited: the pole swings all the way round. -->
        <joint name="hinge" type="hinge" axis="0 1 0" limited="false"/>
        <!-- Tilted 1 mm in x, which puts the pole's centre of mass off the hinge axis. -->
        <geom name="cpole" type="capsule" size="0.049 0.3" fromto="0 0 0 0.001 0 0.6"/>
      </body>
    </body>
  </worldbody>
</mujoco>
