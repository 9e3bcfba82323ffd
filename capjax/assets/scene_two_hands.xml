<!--
  capjax scene "two_hands": feet on flat ground and both hands on a wall in front of the robot,
  as when leaning on it (4 contacts: two coplanar soles and two vertical hand contacts).
  (Hands on two opposite side walls would let the point-mass model squeeze the walls for
  unbounded friction: every push would be capturable, which makes a poor benchmark.)
  The wall is a static body whose frame lies on its face (z = normal, pointing at the robot,
  -x); target_<side>_hand is the hand sphere's centre when it touches (3.5 cm off the face).
  Keyframe 0: standing still, soles flat, both hands touching the wall.
-->
<mujoco model="capjax_two_hands">
  <include file="humanoid.xml"/>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" class="env" type="plane" size="0 0 0.05"/>
    <site name="target_r_sole" pos="0 -0.095 0" size="0.01"/>
    <site name="target_l_sole" pos="0 0.095 0" size="0.01"/>
    <body name="front_wall" pos="0.45 0 1.0" zaxis="-1 0 0">
      <geom name="front_wall" class="env" type="box" size="0.8 0.8 0.05" pos="0 0 -0.05" rgba="0.7 0.65 0.55 1"/>
      <site name="target_r_hand" pos="0 -0.25 0.035" size="0.01"/>
      <site name="target_l_hand" pos="0 0.25 0.035" size="0.01"/>
    </body>
  </worldbody>
  <keyframe>
    <!-- qpos: base position, base quaternion; right leg, left leg; chest, head, right arm, left arm -->
    <key name="stand" qpos="-0.025697877 0 0.774804843 0.999963045 0 -0.008597055 0
              0 0 -0.280594309 0.512336143 -0.214547512 0 0 0 -0.280594309 0.512336143 -0.214547512 0
              0 -0.099 0 0.044765853 -0.571713888 -0.091454751 0.041589932 -0.858233587 7.417e-06 -0.111233687 0.016552699 -0.571713888 0.091454751 -0.041589932 -0.858233587 -7.417e-06 -0.111233687 -0.016552699"/>
  </keyframe>
</mujoco>
