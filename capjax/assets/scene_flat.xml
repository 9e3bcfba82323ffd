<!--
  capjax scene "flat": the humanoid with both feet on flat ground (2 coplanar contacts).
  World sites target_<robot site> mark where the IK of capjax.mjx.scenes.solve_keyframe put
  the robot's sites: their z axis is the surface normal (into the robot).
  Keyframe 0: standing still in a half-sitting posture, soles flat on the floor.
-->
<mujoco model="capjax_flat">
  <include file="humanoid.xml"/>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" class="env" type="plane" size="0 0 0.05"/>
    <site name="target_r_sole" pos="0 -0.095 0" size="0.01"/>
    <site name="target_l_sole" pos="0 0.095 0" size="0.01"/>
  </worldbody>
  <keyframe>
    <!-- qpos: base position, base quaternion; right leg, left leg; chest, head, right arm, left arm -->
    <key name="stand" qpos="-0.009409821 0 0.776208104 0.99999996 0 -0.000284118 0
              0 0 -0.265287117 0.4995148 -0.233659447 0 0 0 -0.265287117 0.4995148 -0.233659447 0
              0 -0.010787081 0 -0.000450586 0.102341558 -0.149968133 4.489e-06 -0.399189978 0 5.8912e-05 8.4e-07 0.102341558 0.149968133 -4.489e-06 -0.399189978 0 5.8912e-05 -8.4e-07"/>
  </keyframe>
</mujoco>
