<!--
  capjax humanoid: an HRP-2-like robot written for this project (MJCF, primitive geoms only).

  Close to the robot of the paper's experiments (Del Prete et al. 2018, Sec. V and App. D):
    * about 1.5 m tall standing, 58.0 kg total mass;
    * a free base (the pelvis) plus 30 hinge joints, in qpos / actuator order:
        right leg 6, left leg 6 (hip yaw, hip roll, hip pitch, knee, ankle pitch, ankle roll),
        chest 2 (yaw, pitch), head 2 (yaw, pitch),
        right arm 7, left arm 7 (shoulder pitch, roll, yaw, elbow, wrist yaw, pitch, roll);
    * flat soles of 0.2 x 0.14 m, a sphere hand (radius 3.5 cm) at the end of each arm;
    * one torque motor per joint (gear 1) whose ctrlrange / forcerange is the torque limit:
      50 to 280 Nm for legs, chest and arms, 10 to 20 Nm for the neck and wrists (as on
      HRP-2, those are much weaker).

  Frames: x forward, y left, z up. With all joints at zero the robot stands straight with
  the arms hanging; hip pitch / knee / ankle pitch bend the leg in the sagittal plane
  (knee flexion is positive, hip flexion negative), shoulder pitch < 0 raises the arm
  forward, elbow < 0 bends it.

  Joint velocity limits (rad/s, MuJoCo has no attribute for them): stored in the custom
  numeric "joint_velocity_limit" (30 values, actuator order) so that a controller can
  clip; capjax.mjx.scenes.JOINT_VELOCITY_LIMITS repeats them in Python:
    hip yaw 4.0, hip roll 3.6, hip pitch 4.4, knee 4.4, ankle pitch 4.8, ankle roll 3.6,
    chest yaw 3.1, chest pitch 2.2, head yaw / pitch 6.0,
    shoulder pitch 4.0, shoulder roll 4.0, shoulder yaw 5.6, elbow 5.6,
    wrist yaw 8.0, wrist pitch 9.1, wrist roll 9.1   (range 2.2 to 9.1 as on HRP-2).

  Collisions: only the soles' contact spheres and the hands can touch the environment, and
  nothing self-collides (this keeps MJX's static contact list short):
    * class "visual": contype 0, conaffinity 0 (all links, the sole boxes);
    * class "contact": contype 0, conaffinity 1 (4 sole-corner spheres per foot, hands);
    * scene geoms use class "env": contype 1, conaffinity 0, so env-env pairs never collide.
  Each sole's box is visual only; its collision is 4 spheres of radius 5 mm whose lowest
  points are the box's 4 bottom corners: on any surface a flat sole then gives exactly its
  4 corners (MJX's box-plane manifold may pick fewer, and box-box differs again).
  Friction: MuJoCo uses the max of the two geoms' friction for a pair, so robot contact
  geoms and env geoms both carry mu = 0.5 (the paper's value).

  This file holds the robot only (no floor, no keyframe); the scenes scene_*.xml include it.
-->
<mujoco model="capjax_humanoid">
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>
  <!-- 2 ms steps (the paper used 1 ms; 2 ms halves the MJX cost and stays stable with the
       armature below); few solver iterations keep MJX fast. -->
  <option timestep="0.002" iterations="8" ls_iterations="8" cone="pyramidal"/>

  <custom>
    <!-- rad/s, one per actuator / hinge joint, in qpos order. -->
    <numeric name="joint_velocity_limit" size="30"
             data="4.0 3.6 4.4 4.4 4.8 3.6  4.0 3.6 4.4 4.4 4.8 3.6  3.1 2.2  6.0 6.0
                   4.0 4.0 5.6 5.6 8.0 9.1 9.1  4.0 4.0 5.6 5.6 8.0 9.1 9.1"/>
  </custom>

  <default>
    <default class="robot">
      <joint type="hinge" damping="0.5" armature="0.1" limited="true"/>
      <motor gear="1" ctrllimited="true" forcelimited="true"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.8 1"/>
      </default>
      <default class="contact">
        <geom contype="0" conaffinity="1" condim="3" friction="0.5 0.005 0.0001" rgba="0.9 0.3 0.2 1"/>
        <default class="sole_corner">
          <!-- massless: the foot's mass is its sole box. -->
          <geom type="sphere" size="0.005" mass="0"/>
        </default>
      </default>
      <default class="arm">
        <joint armature="0.05"/>
      </default>
      <default class="light">
        <!-- neck and wrists: small links, small reflected inertia -->
        <joint armature="0.01" damping="0.1"/>
      </default>
    </default>
    <default class="env">
      <geom contype="1" conaffinity="0" condim="3" friction="0.5 0.005 0.0001" rgba="0.55 0.6 0.55 1"/>
    </default>
  </default>

  <worldbody>
    <!-- pelvis: the root, 11.2 kg. Standing straight its origin is 0.795 m above the soles. -->
    <body name="pelvis" pos="0 0 0.795" childclass="robot">
      <freejoint name="root"/>
      <geom name="pelvis" class="visual" type="box" size="0.09 0.13 0.07" pos="0 0 0.01" mass="11.2"/>

      <!-- ===== right leg (9.4 kg): hip 9 cm below and 9.5 cm beside the pelvis origin,
           thigh 0.3 m, shank 0.3 m, ankle 0.105 m above the sole. ===== -->
      <body name="r_hip_yaw_link" pos="0 -0.095 -0.09">
        <joint name="r_hip_yaw" axis="0 0 1" range="-0.7 0.7"/>
        <geom class="visual" type="cylinder" size="0.045 0.02" mass="0.8"/>
        <body name="r_hip_roll_link">
          <joint name="r_hip_roll" axis="1 0 0" range="-0.6 0.4"/>
          <geom class="visual" type="box" size="0.05 0.04 0.03" mass="1.0"/>
          <body name="r_thigh">
            <joint name="r_hip_pitch" axis="0 1 0" range="-2.2 0.6"/>
            <geom class="visual" type="capsule" fromto="0 0 -0.03 0 0 -0.27" size="0.055" mass="3.5"/>
            <body name="r_shank" pos="0 0 -0.3">
              <joint name="r_knee" axis="0 1 0" range="0 2.6"/>
              <geom class="visual" type="capsule" fromto="0 0 -0.03 0 0 -0.27" size="0.045" mass="2.4"/>
              <body name="r_ankle_link" pos="0 0 -0.3">
                <joint name="r_ankle_pitch" axis="0 1 0" range="-1.3 0.7"/>
                <geom class="visual" type="box" size="0.03 0.03 0.03" mass="0.5"/>
                <body name="r_foot">
                  <joint name="r_ankle_roll" axis="1 0 0" range="-0.6 0.6"/>
                  <!-- sole: 0.2 x 0.14 m, 2 cm thick, bottom 0.105 m below the ankle -->
                  <geom name="r_sole" class="visual" type="box" size="0.1 0.07 0.01" pos="0 0 -0.095" mass="1.2"/>
                  <geom name="r_sole_fl" class="sole_corner" pos=" 0.1  0.07 -0.1"/>
                  <geom name="r_sole_fr" class="sole_corner" pos=" 0.1 -0.07 -0.1"/>
                  <geom name="r_sole_bl" class="sole_corner" pos="-0.1  0.07 -0.1"/>
                  <geom name="r_sole_br" class="sole_corner" pos="-0.1 -0.07 -0.1"/>
                  <site name="r_sole" pos="0 0 -0.105" size="0.01"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- ===== left leg (mirror of the right) ===== -->
      <body name="l_hip_yaw_link" pos="0 0.095 -0.09">
        <joint name="l_hip_yaw" axis="0 0 1" range="-0.7 0.7"/>
        <geom class="visual" type="cylinder" size="0.045 0.02" mass="0.8"/>
        <body name="l_hip_roll_link">
          <joint name="l_hip_roll" axis="1 0 0" range="-0.4 0.6"/>
          <geom class="visual" type="box" size="0.05 0.04 0.03" mass="1.0"/>
          <body name="l_thigh">
            <joint name="l_hip_pitch" axis="0 1 0" range="-2.2 0.6"/>
            <geom class="visual" type="capsule" fromto="0 0 -0.03 0 0 -0.27" size="0.055" mass="3.5"/>
            <body name="l_shank" pos="0 0 -0.3">
              <joint name="l_knee" axis="0 1 0" range="0 2.6"/>
              <geom class="visual" type="capsule" fromto="0 0 -0.03 0 0 -0.27" size="0.045" mass="2.4"/>
              <body name="l_ankle_link" pos="0 0 -0.3">
                <joint name="l_ankle_pitch" axis="0 1 0" range="-1.3 0.7"/>
                <geom class="visual" type="box" size="0.03 0.03 0.03" mass="0.5"/>
                <body name="l_foot">
                  <joint name="l_ankle_roll" axis="1 0 0" range="-0.6 0.6"/>
                  <geom name="l_sole" class="visual" type="box" size="0.1 0.07 0.01" pos="0 0 -0.095" mass="1.2"/>
                  <geom name="l_sole_fl" class="sole_corner" pos=" 0.1  0.07 -0.1"/>
                  <geom name="l_sole_fr" class="sole_corner" pos=" 0.1 -0.07 -0.1"/>
                  <geom name="l_sole_bl" class="sole_corner" pos="-0.1  0.07 -0.1"/>
                  <geom name="l_sole_br" class="sole_corner" pos="-0.1 -0.07 -0.1"/>
                  <site name="l_sole" pos="0 0 -0.105" size="0.01"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- ===== chest (16.6 kg with the yaw link), 12 cm above the pelvis origin ===== -->
      <body name="chest_yaw_link" pos="0 0 0.12">
        <joint name="chest_yaw" axis="0 0 1" range="-0.78 0.78"/>
        <geom class="visual" type="cylinder" size="0.06 0.03" mass="1.0"/>
        <body name="chest">
          <joint name="chest_pitch" axis="0 1 0" range="-0.1 1.0"/>
          <geom name="chest" class="visual" type="box" size="0.11 0.15 0.15" pos="0 0 0.2" mass="14.6"/>

          <!-- ===== head (2.0 kg): neck 38 cm above the chest joint, top of the head 22 cm
               above the neck ===== -->
          <body name="neck_link" pos="0 0 0.38">
            <joint name="head_yaw" class="light" axis="0 0 1" range="-0.78 0.78"/>
            <geom class="visual" type="cylinder" size="0.03 0.02" mass="0.3"/>
            <body name="head">
              <joint name="head_pitch" class="light" axis="0 1 0" range="-0.5 0.7"/>
              <geom name="head" class="visual" type="sphere" size="0.1" pos="0 0 0.12" mass="1.7"/>
            </body>
          </body>

          <!-- ===== right arm (5.2 kg): shoulder 30 cm above the chest joint and 22 cm aside,
               upper arm 0.25 m, forearm 0.25 m, hand centre 7 cm past the wrist ===== -->
          <body name="r_shoulder_pitch_link" pos="0 -0.22 0.3" childclass="arm">
            <joint name="r_shoulder_pitch" axis="0 1 0" range="-3.1 1.0"/>
            <geom class="visual" type="sphere" size="0.05" mass="0.8"/>
            <body name="r_shoulder_roll_link">
              <joint name="r_shoulder_roll" axis="1 0 0" range="-2.6 0.3"/>
              <geom class="visual" type="box" size="0.03 0.03 0.03" mass="0.8"/>
              <body name="r_upper_arm">
                <joint name="r_shoulder_yaw" axis="0 0 1" range="-1.6 1.6"/>
                <geom class="visual" type="capsule" fromto="0 0 -0.04 0 0 -0.22" size="0.04" mass="1.6"/>
                <body name="r_forearm" pos="0 0 -0.25">
                  <joint name="r_elbow" axis="0 1 0" range="-2.4 0"/>
                  <geom class="visual" type="capsule" fromto="0 0 -0.03 0 0 -0.21" size="0.035" mass="1.1"/>
                  <body name="r_wrist_yaw_link" pos="0 0 -0.25">
                    <joint name="r_wrist_yaw" class="light" axis="0 0 1" range="-1.6 1.6"/>
                    <geom class="visual" type="cylinder" size="0.03 0.015" mass="0.3"/>
                    <body name="r_wrist_pitch_link">
                      <joint name="r_wrist_pitch" class="light" axis="0 1 0" range="-1.6 1.6"/>
                      <geom class="visual" type="box" size="0.02 0.02 0.02" mass="0.2"/>
                      <body name="r_hand">
                        <joint name="r_wrist_roll" class="light" axis="1 0 0" range="-1.0 1.0"/>
                        <geom name="r_hand" class="contact" type="sphere" size="0.035" pos="0 0 -0.07" mass="0.4"/>
                        <site name="r_hand" pos="0 0 -0.07" size="0.01"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>

          <!-- ===== left arm (mirror of the right) ===== -->
          <body name="l_shoulder_pitch_link" pos="0 0.22 0.3" childclass="arm">
            <joint name="l_shoulder_pitch" axis="0 1 0" range="-3.1 1.0"/>
            <geom class="visual" type="sphere" size="0.05" mass="0.8"/>
            <body name="l_shoulder_roll_link">
              <joint name="l_shoulder_roll" axis="1 0 0" range="-0.3 2.6"/>
              <geom class="visual" type="box" size="0.03 0.03 0.03" mass="0.8"/>
              <body name="l_upper_arm">
                <joint name="l_shoulder_yaw" axis="0 0 1" range="-1.6 1.6"/>
                <geom class="visual" type="capsule" fromto="0 0 -0.04 0 0 -0.22" size="0.04" mass="1.6"/>
                <body name="l_forearm" pos="0 0 -0.25">
                  <joint name="l_elbow" axis="0 1 0" range="-2.4 0"/>
                  <geom class="visual" type="capsule" fromto="0 0 -0.03 0 0 -0.21" size="0.035" mass="1.1"/>
                  <body name="l_wrist_yaw_link" pos="0 0 -0.25">
                    <joint name="l_wrist_yaw" class="light" axis="0 0 1" range="-1.6 1.6"/>
                    <geom class="visual" type="cylinder" size="0.03 0.015" mass="0.3"/>
                    <body name="l_wrist_pitch_link">
                      <joint name="l_wrist_pitch" class="light" axis="0 1 0" range="-1.6 1.6"/>
                      <geom class="visual" type="box" size="0.02 0.02 0.02" mass="0.2"/>
                      <body name="l_hand">
                        <joint name="l_wrist_roll" class="light" axis="1 0 0" range="-1.0 1.0"/>
                        <geom name="l_hand" class="contact" type="sphere" size="0.035" pos="0 0 -0.07" mass="0.4"/>
                        <site name="l_hand" pos="0 0 -0.07" size="0.01"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- Torque limits [Nm] (ctrlrange = forcerange, gear 1). -->
  <actuator>
    <motor name="r_hip_yaw" joint="r_hip_yaw" class="robot" ctrlrange="-80 80" forcerange="-80 80"/>
    <motor name="r_hip_roll" joint="r_hip_roll" class="robot" ctrlrange="-200 200" forcerange="-200 200"/>
    <motor name="r_hip_pitch" joint="r_hip_pitch" class="robot" ctrlrange="-240 240" forcerange="-240 240"/>
    <motor name="r_knee" joint="r_knee" class="robot" ctrlrange="-280 280" forcerange="-280 280"/>
    <motor name="r_ankle_pitch" joint="r_ankle_pitch" class="robot" ctrlrange="-180 180" forcerange="-180 180"/>
    <motor name="r_ankle_roll" joint="r_ankle_roll" class="robot" ctrlrange="-120 120" forcerange="-120 120"/>
    <motor name="l_hip_yaw" joint="l_hip_yaw" class="robot" ctrlrange="-80 80" forcerange="-80 80"/>
    <motor name="l_hip_roll" joint="l_hip_roll" class="robot" ctrlrange="-200 200" forcerange="-200 200"/>
    <motor name="l_hip_pitch" joint="l_hip_pitch" class="robot" ctrlrange="-240 240" forcerange="-240 240"/>
    <motor name="l_knee" joint="l_knee" class="robot" ctrlrange="-280 280" forcerange="-280 280"/>
    <motor name="l_ankle_pitch" joint="l_ankle_pitch" class="robot" ctrlrange="-180 180" forcerange="-180 180"/>
    <motor name="l_ankle_roll" joint="l_ankle_roll" class="robot" ctrlrange="-120 120" forcerange="-120 120"/>
    <motor name="chest_yaw" joint="chest_yaw" class="robot" ctrlrange="-160 160" forcerange="-160 160"/>
    <motor name="chest_pitch" joint="chest_pitch" class="robot" ctrlrange="-250 250" forcerange="-250 250"/>
    <motor name="head_yaw" joint="head_yaw" class="robot" ctrlrange="-10 10" forcerange="-10 10"/>
    <motor name="head_pitch" joint="head_pitch" class="robot" ctrlrange="-10 10" forcerange="-10 10"/>
    <motor name="r_shoulder_pitch" joint="r_shoulder_pitch" class="robot" ctrlrange="-120 120" forcerange="-120 120"/>
    <motor name="r_shoulder_roll" joint="r_shoulder_roll" class="robot" ctrlrange="-100 100" forcerange="-100 100"/>
    <motor name="r_shoulder_yaw" joint="r_shoulder_yaw" class="robot" ctrlrange="-50 50" forcerange="-50 50"/>
    <motor name="r_elbow" joint="r_elbow" class="robot" ctrlrange="-90 90" forcerange="-90 90"/>
    <motor name="r_wrist_yaw" joint="r_wrist_yaw" class="robot" ctrlrange="-20 20" forcerange="-20 20"/>
    <motor name="r_wrist_pitch" joint="r_wrist_pitch" class="robot" ctrlrange="-15 15" forcerange="-15 15"/>
    <motor name="r_wrist_roll" joint="r_wrist_roll" class="robot" ctrlrange="-10 10" forcerange="-10 10"/>
    <motor name="l_shoulder_pitch" joint="l_shoulder_pitch" class="robot" ctrlrange="-120 120" forcerange="-120 120"/>
    <motor name="l_shoulder_roll" joint="l_shoulder_roll" class="robot" ctrlrange="-100 100" forcerange="-100 100"/>
    <motor name="l_shoulder_yaw" joint="l_shoulder_yaw" class="robot" ctrlrange="-50 50" forcerange="-50 50"/>
    <motor name="l_elbow" joint="l_elbow" class="robot" ctrlrange="-90 90" forcerange="-90 90"/>
    <motor name="l_wrist_yaw" joint="l_wrist_yaw" class="robot" ctrlrange="-20 20" forcerange="-20 20"/>
    <motor name="l_wrist_pitch" joint="l_wrist_pitch" class="robot" ctrlrange="-15 15" forcerange="-15 15"/>
    <motor name="l_wrist_roll" joint="l_wrist_roll" class="robot" ctrlrange="-10 10" forcerange="-10 10"/>
  </actuator>
</mujoco>
