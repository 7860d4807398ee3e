<!-- The bracing scene: the arm of arm.xml, lights, cameras and the table's material.

     The table itself is the paper case's bracing surface (the plane z = 0): bracemj adds it
     through MjSpec from the case file (bracemj/cases/paper.toml), offset by the pad radius so
     that the elbow axis rests on z = 0, with the material "table" below, together with the
     elbow pad and a contact sensor (bracemj.model).
-->
<mujoco model="bracing_scene">
  <include file="arm.xml"/>

  <!-- 1 ms step, see README "Time step and integrator". implicitfast treats the large joint
       damping (D + k^2 d_m = 3.8 N m s/rad) implicitly. The elliptic cone is Coulomb's
       isotropic cone; the pyramidal default showed one-step normal-force dropouts while the
       motor currents build up in the first 0.15 s. -->
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" gravity="0 0 -9.81"/>

  <statistic center="0.55 0 0.3" extent="1.0"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="0" elevation="-10" offwidth="1920" offheight="1080"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.85 0.9 0.95" rgb2="0.45 0.5 0.55" width="256" height="256"/>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.72 0.6 0.45" rgb2="0.68 0.56 0.42"
             width="256" height="256" mark="edge" markrgb="0.6 0.5 0.38"/>
    <material name="table" texture="wood" texrepeat="8 8" reflectance="0.05"/>
  </asset>

  <worldbody>
    <light name="key" pos="1.5 0.5 2.5" dir="-0.5 0 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <!-- Side view, looking along -x at the working area (arm and target circles). -->
    <camera name="side" pos="2.6 0.6 0.35" xyaxes="0 1 0 0 0 1" fovy="40"/>
    <camera name="oblique" pos="2.0 -0.6 1.2" xyaxes="0.6 0.8 0 -0.3 0.22 0.93" fovy="45"/>
  </worldbody>

  <keyframe>
    <!-- The paper's Sec. 4.1 start: elbow braced at (0.4, 0) m, hand at the centre (0.9, 0.5) m,
         both sub-chains elbow-up (bracemj.kinematics.initial_posture; a test keeps them equal). -->
    <key name="braced" qpos="1.1592794807 -2.3185589615 2.7300758075 -1.5707963268"/>
  </keyframe>

</mujoco>
