<!-- A user's own arm, unknown to bracemj: a planar 5-link arm in the x-z plane.

     Frame: x horizontal, z up, gravity -z. Every hinge turns about the world y axis; angles are
     relative and q = 0 lays every link along +x from the base at the origin.
     Links (uniform rods; SI units: m, kg, kg m^2):
       link  joint     length  mass   I = m l^2/12 (about y and z)
       1     shoulder  0.35    1.2    0.01225
       2     upper     0.45    0.9    0.0151875
       3     elbow_j   0.30    0.7    0.00525
       4     fore      0.40    0.6    0.008
       5     wrist_j   0.25    0.4    0.0020833333
     1e-6 about each rod's own axis x. Total mass 3.8 kg, reach 1.75 m.
     Sites: knuckle at the tip of link 2, tool at the tip of link 5.
     The file brings its own option (2 ms, Euler) and position servos; the floor at z = -0.3 is
     scenery only: the arm has no collision geom, so nothing touches it.
-->
<mujoco model="user_arm">
  <option timestep="0.002" integrator="Euler" gravity="0 0 -9.81"/>

  <default>
    <joint type="hinge" axis="0 1 0" damping="1"/>
    <geom type="capsule" size="0.02" contype="0" conaffinity="0" density="0" rgba="0.7 0.4 0.3 1"/>
    <site size="0.015" rgba="0 0.8 0.2 1"/>
    <position kp="100" ctrlrange="-3.1416 3.1416"/>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.3 0.35 0.4" rgb2="0.2 0.25 0.3" width="300" height="300"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
  </asset>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.3" material="grid" contype="1" conaffinity="1"/>

    <body name="base_link">
      <joint name="shoulder"/>
      <inertial pos="0.175 0 0" mass="1.2" diaginertia="1e-6 0.01225 0.01225"/>
      <geom fromto="0 0 0 0.35 0 0"/>
      <body name="upper_link" pos="0.35 0 0">
        <joint name="upper"/>
        <inertial pos="0.225 0 0" mass="0.9" diaginertia="1e-6 0.0151875 0.0151875"/>
        <geom fromto="0 0 0 0.45 0 0"/>
        <site name="knuckle" pos="0.45 0 0"/>
        <body name="middle_link" pos="0.45 0 0">
          <joint name="elbow_j"/>
          <inertial pos="0.15 0 0" mass="0.7" diaginertia="1e-6 0.00525 0.00525"/>
          <geom fromto="0 0 0 0.3 0 0"/>
          <body name="fore_link" pos="0.3 0 0">
            <joint name="fore"/>
            <inertial pos="0.2 0 0" mass="0.6" diaginertia="1e-6 0.008 0.008"/>
            <geom fromto="0 0 0 0.4 0 0"/>
            <body name="hand_link" pos="0.4 0 0">
              <joint name="wrist_j"/>
              <inertial pos="0.125 0 0" mass="0.4" diaginertia="1e-6 0.0020833333333333 0.0020833333333333"/>
              <geom fromto="0 0 0 0.25 0 0"/>
              <site name="tool" pos="0.25 0 0"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder_servo" joint="shoulder"/>
    <position name="upper_servo" joint="upper"/>
    <position name="elbow_servo" joint="elbow_j"/>
    <position name="fore_servo" joint="fore"/>
    <position name="wrist_servo" joint="wrist_j"/>
  </actuator>
</mujoco>
