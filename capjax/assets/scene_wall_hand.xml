<!--
  capjax scene "wall_hand": feet on flat ground and the right hand on a wall to the robot's
  right (3 contacts: two coplanar soles and a vertical hand contact).
  The wall is a static body whose frame lies on its face (z = normal, pointing into the
  room, +y); target_r_hand is the hand sphere's centre when it touches (3.5 cm off the face).
  Keyframe 0: standing still, soles flat, the right hand touching the wall.
-->
<mujoco model="capjax_wall_hand">
  <include file="humanoid.xml"/>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" class="env" type="plane" size="0 0 0.05"/>
    <site name="target_r_sole" pos="0 -0.095 0" size="0.01"/>
    <site name="target_l_sole" pos="0 0.095 0" size="0.01"/>
    <body name="r_wall" pos="0.15 -0.62 1.0" zaxis="0 1 0">
      <geom name="r_wall" class="env" type="box" size="0.8 0.8 0.05" pos="0 0 -0.05" rgba="0.7 0.65 0.55 1"/>
      <site name="target_r_hand" pos="0 0 0.035" size="0.01"/>
    </body>
  </worldbody>
  <keyframe>
    <!-- qpos: base position, base quaternion; right leg, left leg; chest, head, right arm, left arm -->
    <key name="stand" qpos="-0.00295887 0.010738361 0.777549089 0.999475992 -0.003734046 -0.001135859 -0.032132673
              0.064304955 -0.010046867 -0.2481638 0.469954998 -0.219760536 0.01758415 0.064303654 -0.009406187 -0.237526246 0.490544956 -0.250988061 0.016943468
              -0.136632663 -0.099 -3.4186e-05 0.004665514 0.00812852 -0.984969692 0.01369986 -1.0419582 2.163e-06 -0.10922802 0.004996556 0.075885153 0.112013049 -0.005456495 -0.408673642 0 -0.000630707 -0.000998435"/>
  </keyframe>
</mujoco>
