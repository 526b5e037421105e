<!--
  Franka Emika Panda arm with primitive collision geometry and torque (motor) actuators.

  Kinematic and inertial values (body positions/quaternions, joint axes and ranges, masses, inertias,
  joint damping and armature) are those of MuJoCo Menagerie's franka_emika_panda/panda.xml
  (Apache-2.0). The meshes are replaced by capsules/cylinders so the model works offline.
  Torque limits are the Panda's: 87 N m for joints 1-4, 12 N m for joints 5-7. The home
  configuration (Menagerie's "home" keyframe) is scene.HOME_QPOS.

  scene.build_model() inserts a tool (assets/tool_suction.xml or assets/tool_gripper.xml) as a child
  of body "link8" (the flange) and the application's world into <worldbody>. This file alone loads as
  a bare arm.

  Robot geoms use contype=2 conaffinity=1: they collide with the world (default contype=1
  conaffinity=1) but never with each other, so no self-collision pairs need excluding.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <default class="panda">
      <joint armature="0.1" damping="1" axis="0 0 1" range="-2.8973 2.8973"/>
      <geom contype="2" conaffinity="1" group="1" material="panda_white" density="0"/>
      <motor ctrlrange="-87 87"/>
      <default class="panda_wrist">
        <motor ctrlrange="-12 12"/>
      </default>
      <default class="panda_dark">
        <geom material="panda_dark"/>
      </default>
      <default class="finger">
        <joint axis="0 1 0" type="slide" range="0 0.04"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="panda_white" rgba="0.95 0.95 0.95 1" specular="0.5" shininess="0.25"/>
    <material name="panda_dark" rgba="0.25 0.25 0.25 1" specular="0.5" shininess="0.25"/>
    <material name="tool_grey" rgba="0.55 0.57 0.6 1" specular="0.4" shininess="0.3"/>
    <material name="cup_blue" rgba="0.1 0.35 0.75 1"/>
  </asset>

  <worldbody>
    <light name="top" pos="0 0 2.5" dir="0 0 -1" directional="false" diffuse="0.8 0.8 0.8"/>
    <camera name="overview" pos="1.6 -1.2 1.3" xyaxes="0.6 0.8 0 -0.35 0.26 0.9"/>
    <body name="link0" childclass="panda">
      <inertial mass="0.629769" pos="-0.041018 -0.00014 0.049974"
          fullinertia="0.00315 0.00388 0.004285 8.2904e-7 0.00015 8.2299e-6"/>
      <geom name="link0_c0" type="cylinder" size="0.09 0.025" pos="-0.04 0 0.027" class="panda_dark"/>
      <geom name="link0_c1" type="capsule" fromto="0 0 0.06 0 0 0.18" size="0.07"/>
      <body name="link1" pos="0 0 0.333">
        <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762"
            fullinertia="0.70337 0.70661 0.0091170 -0.00013900 0.0067720 0.019169"/>
        <joint name="joint1"/>
        <geom name="link1_c0" type="capsule" fromto="0 0 -0.14 0 0 -0.04" size="0.065"/>
        <geom name="link1_c1" type="cylinder" fromto="0 -0.065 0 0 0.065 0" size="0.06"/>
        <body name="link2" quat="1 -1 0 0">
          <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495"
              fullinertia="0.0079620 2.8110e-2 2.5995e-2 -3.925e-3 1.0254e-2 7.04e-4"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_c0" type="capsule" fromto="0 -0.05 0 0 -0.2 0" size="0.06"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <joint name="joint3"/>
            <inertial mass="3.228604" pos="2.7518e-2 3.9252e-2 -6.6502e-2"
                fullinertia="3.7242e-2 3.6155e-2 1.083e-2 -4.761e-3 -1.1396e-2 -1.2805e-2"/>
            <geom name="link3_c0" type="capsule" fromto="0 0 -0.12 0 0 -0.02" size="0.06"/>
            <geom name="link3_c1" type="capsule" fromto="0.0825 0 -0.07 0.0825 0 0.0" size="0.055"
                class="panda_dark"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial mass="3.587895" pos="-5.317e-2 1.04419e-1 2.7454e-2"
                  fullinertia="2.5853e-2 1.9552e-2 2.8323e-2 7.796e-3 -1.332e-3 8.641e-3"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_c0" type="cylinder" fromto="0 0 -0.055 0 0 0.055" size="0.06"/>
              <geom name="link4_c1" type="capsule" fromto="-0.02 0.05 0 -0.0825 0.11 0" size="0.055"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial mass="1.225946" pos="-1.1953e-2 4.1065e-2 -3.8437e-2"
                    fullinertia="3.5549e-2 2.9474e-2 8.627e-3 -2.117e-3 -4.037e-3 2.29e-4"/>
                <joint name="joint5"/>
                <geom name="link5_c0" type="capsule" fromto="0 0 -0.26 0 0 -0.14" size="0.055"/>
                <geom name="link5_c1" type="capsule" fromto="0 0.07 -0.13 0 0.07 -0.02" size="0.035"/>
                <geom name="link5_c2" type="cylinder" fromto="0 0 -0.06 0 0 0.03" size="0.055"/>
                <body name="link6" quat="1 1 0 0">
                  <inertial mass="1.666555" pos="6.0149e-2 -1.4117e-2 -1.0517e-2"
                      fullinertia="1.964e-3 4.354e-3 5.433e-3 1.09e-4 -1.158e-3 3.41e-4"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_c0" type="capsule" fromto="0 0 -0.03 0 0 0.01" size="0.05"
                      class="panda_dark"/>
                  <geom name="link6_c1" type="capsule" fromto="0.02 0 0 0.088 0 0" size="0.045"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial mass="7.35522e-01" pos="1.0517e-2 -4.252e-3 6.1597e-2"
                        fullinertia="1.2516e-2 1.0027e-2 4.815e-3 -4.28e-4 -1.196e-3 -7.41e-4"/>
                    <joint name="joint7"/>
                    <geom name="link7_c0" type="cylinder" fromto="0 0 -0.02 0 0 0.1" size="0.045"
                        class="panda_dark"/>
                    <body name="link8" pos="0 0 0.107">
                      <site name="flange" size="0.005" rgba="1 0 0 0.5" group="4"/>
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

  <actuator>
    <motor class="panda" name="torque1" joint="joint1"/>
    <motor class="panda" name="torque2" joint="joint2"/>
    <motor class="panda" name="torque3" joint="joint3"/>
    <motor class="panda" name="torque4" joint="joint4"/>
    <motor class="panda_wrist" name="torque5" joint="joint5"/>
    <motor class="panda_wrist" name="torque6" joint="joint6"/>
    <motor class="panda_wrist" name="torque7" joint="joint7"/>
  </actuator>

</mujoco>
