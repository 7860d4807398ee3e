<!-- The bracing scene: the arm of arm.xml, the table (plane z = 0), lights and cameras.

     The table is the only geom the arm can touch, and only through the elbow pad.
     Table friction is Coulomb friction between pad and table (mu, sliding); the scenario
     may change it through MjSpec (see bracemj.model).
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
    <!-- Table top. The elbow pad (radius r_pad = 5 mm) is centred on the elbow axis, so the top
         face sits r_pad below z = 0: the elbow axis then rests exactly on the plane z = 0 of the
         paper's constraint C = z_2 = 0 (see README, "Geometry"). -->
    <!-- A finite 2.4 m x 2.0 m top drawn with a 0.2 m grid: MuJoCo collides planes as infinite
         whatever their size (the same run is bit-identical), and the infinite plane cost about
         7 ms more per 640x480 frame on a software renderer (Mesa llvmpipe). -->
    <geom name="table" type="plane" size="1.2 1.0 0.2" pos="0 0.6 -0.005" material="table"
          contype="0" conaffinity="1" condim="3" friction="0.5 0.005 0.0001"/>
    <!-- Side view, looking along -x at the working area (arm and target circles). -->
    <camera name="side" pos="2.6 0.6 0.35" xyaxes="0 1 0 0 0 1" fovy="40"/>
    <camera name="oblique" pos="2.0 -0.6 1.2" xyaxes="0.6 0.8 0 -0.3 0.22 0.93" fovy="45"/>
  </worldbody>

  <keyframe>
    <!-- The paper's Sec. 4.1 start: elbow braced at (0.4, 0) m, hand at the centre (0.9, 0.5) m,
         both sub-chains elbow-up (bracemj.kinematics.initial_posture; a test keeps them equal). -->
    <key name="braced" qpos="1.1592794807 -2.3185589615 2.7300758075 -1.5707963268"/>
  </keyframe>

  <sensor>
    <jointpos name="q1" joint="joint1"/>
    <jointpos name="q2" joint="joint2"/>
    <jointpos name="q3" joint="joint3"/>
    <jointpos name="q4" joint="joint4"/>
    <jointvel name="qdot1" joint="joint1"/>
    <jointvel name="qdot2" joint="joint2"/>
    <jointvel name="qdot3" joint="joint3"/>
    <jointvel name="qdot4" joint="joint4"/>
    <framepos name="elbow_pos" objtype="site" objname="elbow"/>
    <framepos name="hand_pos" objtype="site" objname="hand"/>
    <!-- Contact force in the contact frame: (normal, tangent1, tangent2) [N]. -->
    <contact name="elbow_contact" geom1="elbow_pad" data="found force" num="1"/>
  </sensor>
</mujoco>
