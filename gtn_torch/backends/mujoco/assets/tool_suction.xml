<!--
  Suction-cup tool, inserted by scene.build_model() as a child of the Panda's "link8" (flange).
  The body is rotated like the Franka hand (-45 deg about z) so that the tool frame "ee_site" has the
  same orientation for both tools. "ee_site" sits at the cup's face (10 cm below the flange), z axis
  pointing out of the cup.

  Suction is a weld equality per graspable object (body1 = "suction_tool"), created inactive by
  build_model(); the backend writes the current relative pose into eq_data and activates it when the
  cup face is within a few millimetres of the object. The cup's friction is deliberately high (2) so
  it can also push objects by friction.
-->
<mujoco model="tool_suction">
  <worldbody>
    <body name="suction_tool" quat="0.9238795 0 0 -0.3826834" childclass="panda">
      <inertial mass="0.35" pos="0 0 0.04" diaginertia="4e-4 4e-4 2e-4"/>
      <geom name="suction_mount" type="cylinder" size="0.035 0.01" pos="0 0 0.01" material="tool_grey"/>
      <geom name="suction_shaft" type="cylinder" size="0.012 0.035" pos="0 0 0.055" material="tool_grey"/>
      <geom name="suction_cup" type="cylinder" size="0.018 0.005" pos="0 0 0.095" material="cup_blue"
          friction="2 0.01 0.001" condim="4"/>
      <site name="ee_site" pos="0 0 0.1" size="0.004" rgba="1 0.2 0.2 0.6" group="4"/>
    </body>
  </worldbody>
</mujoco>
