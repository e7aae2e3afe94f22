<mujoco model="jimi_autonomous">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false" />
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="10" />
  <default>
    <default class="jimi">
      <joint type="hinge" axis="0 1 0" />
      <geom contype="1" conaffinity="0" condim="3" group="2" />
      <site group="4" size="0.01" rgba="1 0.5 0 1" />
      <motor ctrllimited="true" />
      <default class="base">
        <joint armature="0" damping="0" limited="false" />
      </default>
      <default class="foot">
        <geom friction="1.0 0.005 0.0001" solref="0.005 1" rgba="0.1 0.1 0.1 1" />
      </default>
    </default>
  </default>
  <worldbody>
    <body name="body" pos="0.0 0.0 0.6900000000000001" childclass="jimi">
      <joint name="base_x" class="base" type="slide" axis="1 0 0" />
      <joint name="base_z" class="base" type="slide" axis="0 0 1" ref="0.6900000000000001" />
      <joint name="base_pitch" class="base" />
      <inertial pos="0.0 -0.043276473799126636 0.1413155021834061" mass="7.328" fullinertia="0.17990567175636824 0.16096874455895194 0.03260211986408297 0.0 0.0 -0.04481538520742357" />
      <geom name="body_shell" pos="0.0 0.0 0.155" rgba="0.15 0.15 0.17 1.0" type="box" size="0.06 0.05 0.255" />
      <geom name="hip_actuator" pos="0.0 -0.11 0.0" rgba="0.7 0.72 0.75 1.0" type="cylinder" size="0.062 0.045" zaxis="0 1 0" />
      <geom name="electronics" pos="0.0 0.0 0.12" rgba="0.2 0.5 0.25 1.0" type="box" size="0.05 0.04 0.06" />
      <geom name="battery_computer" pos="0.0 0.0 0.3" rgba="0.2 0.3 0.6 1.0" type="box" size="0.05 0.04 0.08" />
      <site name="imu" pos="0.0 0.0 0.2" />
      <site name="hip" pos="0.0 0.0 0.0" />
      <body name="thigh" pos="0.0 0.0 0.0">
        <joint name="hip" range="-1.6 1.6" armature="0.0072250000000000005" damping="0.057800000000000004" />
        <inertial pos="0.0 0.1578153484269333 -0.03046162893266687" mass="3.401" fullinertia="0.03206676461472116 0.03011988457590905 0.007703839372145449 0.0 0.0 -0.007025670097030287" />
        <geom name="thigh_beam" pos="0.0 0.09 -0.2" rgba="0.15 0.15 0.17 1.0" type="box" size="0.025 0.02 0.2" />
        <geom name="knee_actuator" pos="0.0 0.17 0.0" rgba="0.7 0.72 0.75 1.0" type="cylinder" size="0.062 0.045" zaxis="0 1 0" />
        <body name="shank" pos="0.0 0.0 -0.4">
          <joint name="knee" range="0.0 2.6" armature="0.0072250000000000005" damping="0.057800000000000004" />
          <inertial pos="0.0 0.09 -0.135" mass="0.171" fullinertia="0.00104844375 0.00104844375 1.92375e-05 0.0 0.0 0.0" />
          <geom name="shank_tube" pos="0.0 0.09 -0.135" rgba="0.15 0.15 0.17 1.0" type="cylinder" size="0.015 0.135" />
          <site name="knee" pos="0 0 0" />
          <geom name="foot" class="foot" type="sphere" size="0.02" pos="0.0 0.09 -0.27" />
          <site name="foot" type="sphere" size="0.022000000000000002" pos="0.0 0.09 -0.27" />
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="hip" joint="hip" class="jimi" ctrlrange="-65.0 65.0" />
    <motor name="knee" joint="knee" class="jimi" ctrlrange="-65.0 65.0" />
  </actuator>
  <sensor>
    <jointpos name="hip_pos" joint="hip" />
    <jointvel name="hip_vel" joint="hip" />
    <actuatorfrc name="hip_torque" actuator="hip" />
    <jointpos name="knee_pos" joint="knee" />
    <jointvel name="knee_vel" joint="knee" />
    <actuatorfrc name="knee_torque" actuator="knee" />
    <gyro name="imu_gyro" site="imu" />
    <accelerometer name="imu_acc" site="imu" />
    <framequat name="imu_quat" objtype="site" objname="imu" />
    <framepos name="foot_pos" objtype="site" objname="foot" />
    <touch name="foot_touch" site="foot" />
  </sensor>
  <keyframe>
    <key name="home" qpos="0.0 0.539242624277372 0.0 -0.5380030426621236 1.4" ctrl="0 0" />
  </keyframe>
</mujoco>
