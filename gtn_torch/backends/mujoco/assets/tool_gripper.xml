<!--
  Franka hand (parallel gripper), inserted by scene.build_model() as a child of "link8" (flange).
  Body pose, inertial values and finger joints are Menagerie's franka_emika_panda/panda.xml; the
  meshes are replaced by boxes. The finger pads carry friction 1.5 (condim 4) so that a ~100 g object
  is held firmly.

  Both fingers are coupled by an equality and driven through the tendon "split" (the mean finger
  opening, 0..0.04 m) by the position actuator "gripper": ctrl is the target opening per finger in
  metres (0.04 open, 0 closed). Its force limit is the Franka hand's 70 N continuous force.
  "ee_site" is the tool centre point between the pads (0.1034 m below the flange).
-->
<mujoco model="tool_gripper">
  <worldbody>
    <body name="hand" quat="0.9238795 0 0 -0.3826834" childclass="panda">
      <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
      <geom name="hand_c0" type="cylinder" size="0.04 0.006" pos="0 0 0.006" class="panda_dark"/>
      <geom name="hand_c1" type="box" size="0.03 0.1 0.024" pos="0 0 0.034"/>
      <site name="ee_site" pos="0 0 0.1034" size="0.004" rgba="1 0.2 0.2 0.6" group="4"/>
      <body name="left_finger" pos="0 0 0.0584">
        <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
        <joint name="finger_joint1" class="finger"/>
        <geom name="left_finger_c0" type="box" size="0.01 0.006 0.018" pos="0 0.0115 0.02" class="panda_dark"/>
        <geom name="left_pad" type="box" size="0.0085 0.004 0.0095" pos="0 0.0055 0.0445"
            friction="1.5 0.01 0.001" condim="4" class="panda_dark"/>
      </body>
      <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1">
        <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
        <joint name="finger_joint2" class="finger"/>
        <geom name="right_finger_c0" type="box" size="0.01 0.006 0.018" pos="0 0.0115 0.02" class="panda_dark"/>
        <geom name="right_pad" type="box" size="0.0085 0.004 0.0095" pos="0 0.0055 0.0445"
            friction="1.5 0.01 0.001" condim="4" class="panda_dark"/>
      </body>
    </body>
  </worldbody>

  <tendon>
    <fixed name="split">
      <joint joint="finger_joint1" coef="0.5"/>
      <joint joint="finger_joint2" coef="0.5"/>
    </fixed>
  </tendon>

  <equality>
    <joint name="finger_coupling" joint1="finger_joint1" joint2="finger_joint2" solimp="0.95 0.99 0.001"
        solref="0.005 1"/>
  </equality>

  <actuator>
    <general name="gripper" tendon="split" ctrlrange="0 0.04" forcerange="-70 70"
        gainprm="1000 0 0" biasprm="0 -1000 -40" biastype="affine"/>
  </actuator>
</mujoco>
