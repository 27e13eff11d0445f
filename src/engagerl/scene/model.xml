<!-- The interaction scene of engagerl.scene: a small humanoid robot standing on a table points at
     one of six cubes; a seated person turns the head. Written for EngageRL (BSD-3-Clause), no
     downloaded assets. Units: metres, kilograms, radians. World frame: x from the robot towards
     the person, z up; the table top is at z = 0.72.

     engagerl.scene.sim places the six cubes at run time on an arc around the person's neck axis,
     at the yaws of the task's cube_yaws, so the positions below are only the defaults
     (-50, -30, -10, 10, 30, 50 degrees at 0.6 m).

     Collision filter: only the robot's arm collides (contype 1), and only with the robot's own
     body and head and with the table (conaffinity 1): a contact is a self-collision of the
     gesture or the arm hitting the table. Everything else has contype = conaffinity = 0. -->
<mujoco model="engagerl-scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="1024"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
  </visual>
  <default>
    <geom contype="0" conaffinity="0" density="1000"/>
    <joint damping="0.5" armature="0.002"/>
    <default class="arm">
      <geom contype="1" conaffinity="0" type="capsule" size="0.018" rgba="0.93 0.93 0.95 1"/>
      <joint damping="0.3"/>
    </default>
    <default class="robotbody">
      <geom contype="0" conaffinity="1" rgba="0.93 0.93 0.95 1"/>
    </default>
    <default class="cube">
      <geom type="box" size="0.03 0.03 0.03"/>
    </default>
  </default>

  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.30 0.31 0.33" rgb2="0.26 0.27 0.29"
             width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="8 8"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.62 0.72" rgb2="0.12 0.13 0.16"
             width="256" height="256"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.2 -1.2 2.6" dir="-0.1 0.45 -1" diffuse="0.55 0.55 0.55"
           castshadow="true"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor"/>

    <!-- Table: top 1.35 m x 1.1 m, surface at z = 0.72. -->
    <geom name="table_top" type="box" pos="0.0 0 0.70" size="0.70 0.55 0.02" contype="0"
          conaffinity="1" rgba="0.62 0.63 0.66 1"/>
    <geom name="table_leg1" type="box" pos="0.64 0.49 0.34" size="0.03 0.03 0.34" rgba="0.35 0.35 0.37 1"/>
    <geom name="table_leg2" type="box" pos="0.64 -0.49 0.34" size="0.03 0.03 0.34" rgba="0.35 0.35 0.37 1"/>
    <geom name="table_leg3" type="box" pos="-0.64 0.49 0.34" size="0.03 0.03 0.34" rgba="0.35 0.35 0.37 1"/>
    <geom name="table_leg4" type="box" pos="-0.64 -0.49 0.34" size="0.03 0.03 0.34" rgba="0.35 0.35 0.37 1"/>

    <!-- Six cubes (6 cm), distinct hues: red, orange, yellow, green, blue, magenta. -->
    <body name="cube1" pos="0.4643 0.4596 0.75"><geom name="cube1" class="cube" rgba="0.90 0.10 0.10 1"/></body>
    <body name="cube2" pos="0.3304 0.3000 0.75"><geom name="cube2" class="cube" rgba="1.00 0.55 0.00 1"/></body>
    <body name="cube3" pos="0.2591 0.1042 0.75"><geom name="cube3" class="cube" rgba="0.95 0.90 0.05 1"/></body>
    <body name="cube4" pos="0.2591 -0.1042 0.75"><geom name="cube4" class="cube" rgba="0.10 0.75 0.15 1"/></body>
    <body name="cube5" pos="0.3304 -0.3000 0.75"><geom name="cube5" class="cube" rgba="0.10 0.30 0.95 1"/></body>
    <body name="cube6" pos="0.4643 -0.4596 0.75"><geom name="cube6" class="cube" rgba="0.80 0.10 0.85 1"/></body>

    <!-- The robot, about NAO's size (0.58 m), standing on the table at x = -0.45, facing +x. -->
    <body name="robot" pos="-0.45 0 0.72">
      <geom name="r_leg_l" class="robotbody" type="capsule" fromto="0 0.035 0.02 0 0.035 0.25" size="0.028"/>
      <geom name="r_leg_r" class="robotbody" type="capsule" fromto="0 -0.035 0.02 0 -0.035 0.25" size="0.028"/>
      <geom name="r_foot_l" class="robotbody" type="box" pos="0.02 0.035 0.01" size="0.05 0.03 0.01"/>
      <geom name="r_foot_r" class="robotbody" type="box" pos="0.02 -0.035 0.01" size="0.05 0.03 0.01"/>
      <geom name="r_torso" class="robotbody" type="box" pos="0 0 0.345" size="0.042 0.06 0.09"/>
      <geom name="r_chest" class="robotbody" type="box" pos="0.043 0 0.36" size="0.002 0.035 0.035"
            rgba="0.15 0.45 0.85 1"/>
      <!-- the left arm hangs still -->
      <geom name="r_arm_left" class="robotbody" type="capsule" fromto="0.01 0.105 0.42 0.02 0.108 0.23"
            size="0.018"/>
      <body name="r_head" pos="0 0 0.52">
        <geom name="r_head" class="robotbody" type="sphere" size="0.06"/>
        <geom name="r_eye_l" type="sphere" pos="0.052 0.022 0.012" size="0.012" rgba="0.1 0.5 0.95 1"/>
        <geom name="r_eye_r" type="sphere" pos="0.052 -0.022 0.012" size="0.012" rgba="0.1 0.5 0.95 1"/>
        <!-- The robot's head camera, looking at the person over the cubes. -->
        <camera name="robot_head" pos="0.062 0 0.0" xyaxes="0 -1 0 0.2 0 1" fovy="60"/>
        <!-- The robot's face-tracking camera (a narrow field of view on the person's head),
             read by the camera tracker. -->
        <camera name="robot_tracker" mode="targetbody" target="face_target" pos="0.062 0 0.02"
                fovy="16"/>
      </body>
      <!-- The pointing arm (right): shoulder yaw (azimuth), shoulder pitch (elevation), elbow,
           wrist. At zero the arm points straight ahead, horizontally. -->
      <body name="r_shoulder" pos="0.01 -0.105 0.42" gravcomp="1">
        <joint name="shoulder_yaw" type="hinge" axis="0 0 1" range="-1.2 1.2"/>
        <inertial pos="0 0 0" mass="0.05" diaginertia="2e-5 2e-5 2e-5"/>
        <body name="r_upperarm" gravcomp="1">
          <joint name="shoulder_pitch" type="hinge" axis="0 1 0" range="-0.6 1.75"/>
          <geom name="r_upperarm" class="arm" fromto="0.03 0 0 0.105 0 0"/>
          <body name="r_forearm" pos="0.105 0 0" gravcomp="1">
            <joint name="elbow" type="hinge" axis="0 1 0" range="-1.5 0.05"/>
            <geom name="r_forearm" class="arm" fromto="0.025 0 0 0.09 0 0" size="0.016"/>
            <body name="r_hand" pos="0.09 0 0" gravcomp="1">
              <joint name="wrist" type="hinge" axis="0 1 0" range="-0.8 0.8"/>
              <geom name="r_hand" class="arm" fromto="0.02 0 0 0.045 0 0" size="0.014"
                    rgba="0.15 0.45 0.85 1"/>
              <site name="fingertip" pos="0.06 0 0" size="0.005"/>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- The person, seated behind the far end of the table, facing -x. The neck's yaw axis passes
         through (0.85, 0, z); yaw 0 looks at the robot, positive yaw turns towards -y. -->
    <geom name="chair_seat" type="box" pos="1.02 0 0.45" size="0.2 0.22 0.03" rgba="0.30 0.22 0.16 1"/>
    <geom name="chair_back" type="box" pos="1.21 0 0.75" size="0.02 0.22 0.30" rgba="0.30 0.22 0.16 1"/>
    <body name="person" pos="0.85 0 0" euler="0 0 3.14159265358979">
      <geom name="p_thigh_l" type="capsule" fromto="-0.14 -0.09 0.53 0.18 -0.09 0.54" size="0.06" rgba="0.20 0.22 0.35 1"/>
      <geom name="p_thigh_r" type="capsule" fromto="-0.14 0.09 0.53 0.18 0.09 0.54" size="0.06" rgba="0.20 0.22 0.35 1"/>
      <geom name="p_torso" type="capsule" fromto="-0.09 0 0.6 -0.03 0 0.98" size="0.14" rgba="0.25 0.42 0.55 1"/>
      <geom name="p_arm_l" type="capsule" fromto="-0.05 -0.19 1.0 0.04 -0.2 0.8" size="0.045" rgba="0.25 0.42 0.55 1"/>
      <geom name="p_arm_r" type="capsule" fromto="-0.05 0.19 1.0 0.04 0.2 0.8" size="0.045" rgba="0.25 0.42 0.55 1"/>
      <geom name="p_forearm_l" type="capsule" fromto="0.04 -0.2 0.8 0.26 -0.15 0.77" size="0.038" rgba="0.87 0.68 0.55 1"/>
      <geom name="p_forearm_r" type="capsule" fromto="0.04 0.2 0.8 0.26 0.15 0.77" size="0.038" rgba="0.87 0.68 0.55 1"/>
      <body name="p_neck" pos="0 0 1.08">
        <joint name="neck_yaw" type="hinge" axis="0 0 1" range="-1.5 1.5" damping="0.0"/>
        <geom name="p_neck" type="capsule" fromto="-0.01 0 0.0 0 0 0.07" size="0.042" rgba="0.87 0.68 0.55 1"/>
        <body name="p_head" pos="0 0 0.14">
          <joint name="neck_pitch" type="hinge" axis="0 1 0" range="-0.4 0.9" damping="0.0"/>
          <!-- an adult head: 4.5 kg, yaw inertia 0.022 kg m^2 -->
          <inertial pos="0 0 0" mass="4.5" diaginertia="0.024 0.024 0.02"/>
          <geom name="p_head" type="ellipsoid" size="0.095 0.08 0.11" rgba="0.87 0.68 0.55 1"/>
          <geom name="p_hair" type="ellipsoid" pos="-0.025 0 0.04" size="0.09 0.084 0.09" rgba="0.22 0.14 0.08 1"/>
          <geom name="p_nose" type="capsule" fromto="0.085 0 -0.005 0.118 0 -0.022" size="0.015" rgba="0.80 0.55 0.45 1"/>
          <geom name="p_eye_l" type="sphere" pos="0.078 -0.032 0.025" size="0.015" rgba="0.98 0.98 0.98 1"/>
          <geom name="p_eye_r" type="sphere" pos="0.078 0.032 0.025" size="0.015" rgba="0.98 0.98 0.98 1"/>
          <geom name="p_pupil_l" type="sphere" pos="0.091 -0.032 0.025" size="0.008" rgba="0.05 0.05 0.05 1"/>
          <geom name="p_pupil_r" type="sphere" pos="0.091 0.032 0.025" size="0.008" rgba="0.05 0.05 0.05 1"/>
          <site name="face" pos="0.118 0 0" size="0.004"/>
        </body>
      </body>
    </body>

    <body name="lookat" pos="0.3 0 0.92"/>
    <body name="face_target" pos="0.85 0 1.2"/>
    <!-- The overview camera: behind the robot, to its left (the side of cubes 1-3), above; aimed past the cubes at the person. -->
    <camera name="overview" mode="targetbody" target="lookat" pos="-1.3 0.85 1.8" fovy="40"/>
  </worldbody>

  <actuator>
    <!-- Position servos (PD: kp, and kv as damping). For their inertia the head's yaw servo has
         a natural frequency of 30 rad/s and a damping ratio of 0.89 (pitch: 28 rad/s, 0.83);
         the arm's, 37-51 rad/s, overdamped (they track a minimum-jerk reference). -->
    <position name="shoulder_yaw" joint="shoulder_yaw" kp="6" kv="0.25" ctrlrange="-1.2 1.2"/>
    <position name="shoulder_pitch" joint="shoulder_pitch" kp="8" kv="0.3" ctrlrange="-0.6 1.75"/>
    <position name="elbow" joint="elbow" kp="4" kv="0.12" ctrlrange="-1.5 0.05"/>
    <position name="wrist" joint="wrist" kp="1" kv="0.03" ctrlrange="-0.8 0.8"/>
    <position name="neck_yaw" joint="neck_yaw" kp="20" kv="1.2" ctrlrange="-1.5 1.5"/>
    <position name="neck_pitch" joint="neck_pitch" kp="20" kv="1.2" ctrlrange="-0.4 0.9"/>
  </actuator>

  <sensor>
    <!-- What the head-pose tracker reads: the head's yaw (the neck yaw hinge is the first joint
         below the person's torso, so it is the heading of the face). -->
    <jointpos name="head_yaw" joint="neck_yaw"/>
    <jointpos name="head_pitch" joint="neck_pitch"/>
    <framexaxis name="face_direction" objtype="site" objname="face"/>
  </sensor>
</mujoco>
