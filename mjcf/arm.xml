<!-- Four-link planar bracing manipulator of Kondo, Minami, Li and Yanou (Sec. 4).

     Task frame: y horizontal, z up, gravity -z; the arm moves in the y-z plane and every
     joint axis is x. Joint 1 sits at the origin on the table plane z = 0. Joint angles are
     relative; q = 0 lays every link along +y.

     Links are uniform slender rods: m = 1.0 kg, l = 0.5 m, so about the joint-parallel axis
     through the centre I = m l^2 / 12 = 0.0208333 kg m^2. The rod's own axis gets a small
     nonzero inertia (it never rotates about it) so the inertia is physical.

     The arm has no collision geom: bracemj adds a 5 mm collision pad at each braced site
     (here the elbow) and the bracing surface (bracemj.model).

     Motors (Eqs. 20-22): one <dcmotor> per joint, gear = reduction ratio k = 3. MuJoCo applies
     joint torque k K I, back-EMF K k qdot, and reflects armature and damping by k^2:
       armature = I_m = 1.64e-4 kg m^2 -> k^2 I_m = 1.476e-3 kg m^2 at the joint,
       damping  = d_m = 0.1 N m s/rad (rotor side, see README) -> k^2 d_m = 0.9 N m s/rad.
-->
<mujoco model="bracing_arm">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="arm">
      <joint type="hinge" axis="1 0 0" damping="2.9"/>
      <site size="0.012" group="4" rgba="1 0.5 0 1"/>
      <default class="visual">
        <geom type="capsule" size="0.018" fromto="0 0 0 0 0.5 0" contype="0" conaffinity="0"
              group="2" density="0" rgba="0.35 0.45 0.6 1"/>
      </default>
      <default class="motor">
        <dcmotor gear="3" motorconst="0.2" resistance="0.6" inductance="0.1"
                 armature="1.64e-4" damping="0.1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link1" childclass="arm">
      <joint name="joint1"/>
      <inertial pos="0 0.25 0" mass="1.0" diaginertia="0.020833333333333 1e-6 0.020833333333333"/>
      <geom name="link1" class="visual"/>
      <body name="link2" pos="0 0.5 0">
        <joint name="joint2"/>
        <inertial pos="0 0.25 0" mass="1.0" diaginertia="0.020833333333333 1e-6 0.020833333333333"/>
        <geom name="link2" class="visual"/>
        <site name="elbow" pos="0 0.5 0"/>
        <body name="link3" pos="0 0.5 0">
          <joint name="joint3"/>
          <inertial pos="0 0.25 0" mass="1.0" diaginertia="0.020833333333333 1e-6 0.020833333333333"/>
          <geom name="link3" class="visual"/>
          <body name="link4" pos="0 0.5 0">
            <joint name="joint4"/>
            <inertial pos="0 0.25 0" mass="1.0" diaginertia="0.020833333333333 1e-6 0.020833333333333"/>
            <geom name="link4" class="visual"/>
            <site name="hand" pos="0 0.5 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <dcmotor name="motor1" class="motor" joint="joint1"/>
    <dcmotor name="motor2" class="motor" joint="joint2"/>
    <dcmotor name="motor3" class="motor" joint="joint3"/>
    <dcmotor name="motor4" class="motor" joint="joint4"/>
  </actuator>
</mujoco>
