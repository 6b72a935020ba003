<mujoco model="anchored">
  <compiler angle="radian"/>
  <!-- A small MJCF hand: joint anchors off the body origin, a joint equality (mimic), a slide. -->
  <worldbody>
    <body name="palm" pos="0.1 0 0.2" quat="0.9 0.1 0.2 0.3">
      <geom type="box" size="0.04 0.04 0.01"/>
      <body name="p1" pos="0.05 0.01 0" euler="0.2 0 0.4">
        <joint name="a1" type="hinge" axis="0 1 0.3" pos="0 0 0.01" range="-1 1.5"/>
        <geom type="capsule" fromto="0 0 0 0.04 0 0" size="0.008"/>
        <body name="p2" pos="0.04 0 0">
          <joint name="a2" type="hinge" axis="0 1 0" pos="0.005 0 0" range="-1 1.5"/>
          <geom type="sphere" size="0.01" pos="0.02 0 0"/>
          <body name="tip" pos="0.03 0 0"/>
        </body>
      </body>
      <body name="s1" pos="-0.02 0.03 0">
        <joint name="slide" type="slide" axis="1 1 0" range="0 0.03"/>
        <geom type="box" size="0.01 0.01 0.01"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <joint joint1="a2" joint2="a1" polycoef="0.1 0.8 0 0 0"/>
  </equality>
</mujoco>
