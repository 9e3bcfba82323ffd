<!--
  capjax scene "tilted": each foot on its own tilted block (2 non-coplanar contacts).
  Right block: rolled 0.2 rad (its surface leans outward), top 3 cm high.
  Left block: rolled 0.12 rad and pitched -0.15 rad (toes up), top 8 cm high.
  Each block is a static body whose frame is the centre of its top face (z = normal);
  the floor stays for falls. Keyframe 0: standing still, each sole flat on its block.
-->
<mujoco model="capjax_tilted">
  <include file="humanoid.xml"/>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" class="env" type="plane" size="0 0 0.05"/>
    <body name="r_block" pos="0.02 -0.11 0.03" euler="0.2 0 0">
      <geom name="r_block" class="env" type="box" size="0.15 0.1 0.1" pos="0 0 -0.1" rgba="0.5 0.5 0.7 1"/>
      <site name="target_r_sole" size="0.01"/>
    </body>
    <body name="l_block" pos="0 0.11 0.08" euler="0.12 -0.15 0">
      <geom name="l_block" class="env" type="box" size="0.15 0.1 0.1" pos="0 0 -0.1" rgba="0.5 0.5 0.7 1"/>
      <site name="target_l_sole" size="0.01"/>
    </body>
  </worldbody>
  <keyframe>
    <!-- qpos: base position, base quaternion; right leg, left leg; chest, head, right arm, left arm -->
    <key name="stand" qpos="-0.001121283 0.00218409 0.813651522 0.999963794 0.00306237 -0.000578525 0.007918191
              -0.01576072 -0.071418757 -0.196928343 0.330115123 -0.132075435 0.265285078 -0.034028517 -0.006852096 -0.420296935 0.891150191 -0.618769761 0.122056556
              0.001928468 -0.001229675 -2.48e-07 -5.189e-05 0.100276859 -0.125327032 0.003484203 -0.400357693 0 -2.6016e-05 0.000650199 0.100274935 0.174437682 0.003442413 -0.399311343 0 5.0079e-05 0.000643886"/>
  </keyframe>
</mujoco>
