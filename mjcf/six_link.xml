<!-- Six-link planar bracing arm: elbow and wrist braced on the table, hand free above it.

     Task frame as in arm.xml: y horizontal, z up, gravity -z; the arm moves in the y-z plane
     and every joint axis is x. Joint j1 sits at the origin on the table plane z = 0. Joint
     angles are relative; q = 0 lays every link along +y.

     Three two-link sub-chains end at the named sites (all on a joint axis or the tip):
       j1-j2 -> site elbow  (tip of link 2, on the j3 axis), braced on the table z = 0,
       j3-j4 -> site wrist  (tip of link 4, on the j5 axis), braced on the table z = 0,
       j5-j6 -> site hand   (tip of link 6), draws the target circle above the table.
     The arm itself has no collision geom (visual capsules only, density 0): the simulator adds
     collision pads at the braced sites, and the table, from the scene.

     Links are uniform slender rods of m = 0.8 kg each [kg, m, kg m^2]:
       links 1-4: l = 0.4 m, I = m l^2 / 12 = 0.0106666667 kg m^2,
       links 5-6: l = 0.3 m, I = m l^2 / 12 = 0.006 kg m^2,
     about x (joint axis) and z through the centre; 1e-6 kg m^2 about the rod's own axis y
     (it never rotates about it) so the inertia is physical. Total mass 4.8 kg, reach 2.2 m.
     Joint damping 2.9 N m s/rad.

     Motors: one <dcmotor> per joint with the constants of arm.xml's motor class (gear k = 3,
     K = 0.2 N m/A, R = 0.6 Ohm, L = 0.1 H, rotor I_m = 1.64e-4 kg m^2, d_m = 0.1 N m s/rad).
     MuJoCo reflects the rotor inertia and damping by k^2 (k^2 I_m = 1.476e-3 kg m^2 and
     k^2 d_m = 0.9 N m s/rad at the joint) when it builds M and the passive forces; they are
     not folded into dof_armature / dof_damping. The simulator replaces these actuators, but
     the file is usable on its own.
-->
<mujoco model="six_link_arm">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="arm">
      <joint type="hinge" axis="1 0 0" damping="2.9"/>
      <site size="0.012" group="4" rgba="1 0.5 0 1"/>
      <default class="visual">
        <geom type="capsule" size="0.018" fromto="0 0 0 0 0.4 0" contype="0" conaffinity="0"
              group="2" density="0" rgba="0.35 0.45 0.6 1"/>
        <default class="visual_short">
          <geom fromto="0 0 0 0 0.3 0"/>
        </default>
      </default>
      <default class="motor">
        <dcmotor gear="3" motorconst="0.2" resistance="0.6" inductance="0.1"
                 armature="1.64e-4" damping="0.1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link1" childclass="arm">
      <joint name="j1"/>
      <inertial pos="0 0.2 0" mass="0.8" diaginertia="0.010666666666667 1e-6 0.010666666666667"/>
      <geom name="link1" class="visual"/>
      <body name="link2" pos="0 0.4 0">
        <joint name="j2"/>
        <inertial pos="0 0.2 0" mass="0.8" diaginertia="0.010666666666667 1e-6 0.010666666666667"/>
        <geom name="link2" class="visual"/>
        <site name="elbow" pos="0 0.4 0"/>
        <body name="link3" pos="0 0.4 0">
          <joint name="j3"/>
          <inertial pos="0 0.2 0" mass="0.8" diaginertia="0.010666666666667 1e-6 0.010666666666667"/>
          <geom name="link3" class="visual"/>
          <body name="link4" pos="0 0.4 0">
            <joint name="j4"/>
            <inertial pos="0 0.2 0" mass="0.8" diaginertia="0.010666666666667 1e-6 0.010666666666667"/>
            <geom name="link4" class="visual"/>
            <site name="wrist" pos="0 0.4 0"/>
            <body name="link5" pos="0 0.4 0">
              <joint name="j5"/>
              <inertial pos="0 0.15 0" mass="0.8" diaginertia="0.006 1e-6 0.006"/>
              <geom name="link5" class="visual_short"/>
              <body name="link6" pos="0 0.3 0">
                <joint name="j6"/>
                <inertial pos="0 0.15 0" mass="0.8" diaginertia="0.006 1e-6 0.006"/>
                <geom name="link6" class="visual_short"/>
                <site name="hand" pos="0 0.3 0"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <dcmotor name="motor1" class="motor" joint="j1"/>
    <dcmotor name="motor2" class="motor" joint="j2"/>
    <dcmotor name="motor3" class="motor" joint="j3"/>
    <dcmotor name="motor4" class="motor" joint="j4"/>
    <dcmotor name="motor5" class="motor" joint="j5"/>
    <dcmotor name="motor6" class="motor" joint="j6"/>
  </actuator>
</mujoco>
