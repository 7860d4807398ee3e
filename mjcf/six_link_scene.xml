<!-- The six-link bracing scene: the arm of six_link.xml, lights, a skybox and cameras.

     No table geom here: the simulator adds the table plane z = 0 itself (and the collision
     pads at the braced elbow and wrist), using the material named "table" below.
     No keyframe: the braced posture comes from inverse kinematics at run time.
-->
<mujoco model="six_link_scene">
  <include file="six_link.xml"/>

  <!-- 1 ms step and implicitfast, as in scene.xml: the joint damping (2.9 + k^2 d_m = 3.8
       N m s/rad) is treated implicitly; the elliptic cone is Coulomb's isotropic cone. -->
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" gravity="0 0 -9.81"/>

  <statistic center="0 1.0 0.3" extent="1.2"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="180" elevation="-10" offwidth="1920" offheight="1080"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.85 0.9 0.95" rgb2="0.45 0.5 0.55" width="256" height="256"/>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.72 0.6 0.45" rgb2="0.68 0.56 0.42"
             width="256" height="256" mark="edge" markrgb="0.6 0.5 0.38"/>
    <material name="table" texture="wood" texrepeat="8 8" reflectance="0.05"/>
  </asset>

  <worldbody>
    <light name="key" pos="1.5 0.8 2.5" dir="-0.5 0 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <light name="fill" pos="-1.5 1.0 2.0" dir="0.5 0 -1" directional="true" diffuse="0.25 0.25 0.25"
           castshadow="false"/>
    <!-- Side view, looking along -x at the working area: the 2.2 m reach along +y, the braced
         elbow and wrist on z = 0 and the hand circle above them. -->
    <camera name="side" pos="3.0 1.1 0.35" xyaxes="0 1 0 0 0 1" fovy="30"/>
    <camera name="oblique" pos="2.2 -0.6 1.4" xyaxes="0.6 0.8 0 -0.3 0.22 0.93" fovy="50"/>
  </worldbody>
</mujoco>
