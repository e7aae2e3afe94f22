<robot name="stand">
  <link name="world" />
  <joint name="stand_clamp" type="fixed">
    <parent link="world" />
    <child link="body" />
    <origin xyz="0.0 0.0 0.559242624277372" rpy="0.0 0.0 0.0" />
  </joint>
  <link name="body">
    <inertial>
      <origin xyz="0.0 -0.06707487309644669 0.05405245346869713" rpy="0.0 0.0 0.0" />
      <mass value="4.728000000000001" />
      <inertia ixx="0.06395218848646363" ixy="0.0" ixz="0.0" iyy="0.05178244765820643" iyz="-0.017141654568527922" izz="0.02150160016159053" />
    </inertial>
    <visual name="body_shell">
      <origin xyz="0.0 0.0 0.155" rpy="0.0 0.0 0.0" />
      <geometry>
        <box size="0.12 0.1 0.51" />
      </geometry>
      <material name="body_shell_material">
        <color rgba="0.15 0.15 0.17 1.0" />
      </material>
    </visual>
    <visual name="hip_actuator">
      <origin xyz="0.0 -0.11 0.0" rpy="-1.5707963267948966 0.0 0.0" />
      <geometry>
        <cylinder radius="0.062" length="0.09" />
      </geometry>
      <material name="hip_actuator_material">
        <color rgba="0.7 0.72 0.75 1.0" />
      </material>
    </visual>
    <visual name="electronics">
      <origin xyz="0.0 0.0 0.12" rpy="0.0 0.0 0.0" />
      <geometry>
        <box size="0.1 0.08 0.12" />
      </geometry>
      <material name="electronics_material">
        <color rgba="0.2 0.5 0.25 1.0" />
      </material>
    </visual>
  </link>
  <joint name="hip" type="revolute">
    <parent link="body" />
    <child link="thigh" />
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0" />
    <axis xyz="0 1 0" />
    <limit lower="-1.6" upper="1.6" effort="65.0" velocity="10.6" />
    <dynamics damping="0.057800000000000004" friction="0.0" />
  </joint>
  <link name="thigh">
    <inertial>
      <origin xyz="0.0 0.1578153484269333 -0.03046162893266687" rpy="0.0 0.0 0.0" />
      <mass value="3.401" />
      <inertia ixx="0.03206676461472116" ixy="0.0" ixz="0.0" iyy="0.03011988457590905" iyz="-0.007025670097030287" izz="0.007703839372145449" />
    </inertial>
    <visual name="thigh_beam">
      <origin xyz="0.0 0.09 -0.2" rpy="0.0 0.0 0.0" />
      <geometry>
        <box size="0.05 0.04 0.4" />
      </geometry>
      <material name="thigh_beam_material">
        <color rgba="0.15 0.15 0.17 1.0" />
      </material>
    </visual>
    <visual name="knee_actuator">
      <origin xyz="0.0 0.17 0.0" rpy="-1.5707963267948966 0.0 0.0" />
      <geometry>
        <cylinder radius="0.062" length="0.09" />
      </geometry>
      <material name="knee_actuator_material">
        <color rgba="0.7 0.72 0.75 1.0" />
      </material>
    </visual>
  </link>
  <joint name="knee" type="revolute">
    <parent link="thigh" />
    <child link="shank" />
    <origin xyz="0.0 0.0 -0.4" rpy="0.0 0.0 0.0" />
    <axis xyz="0 1 0" />
    <limit lower="0.0" upper="2.6" effort="65.0" velocity="10.6" />
    <dynamics damping="0.057800000000000004" friction="0.0" />
  </joint>
  <link name="shank">
    <inertial>
      <origin xyz="0.0 0.09 -0.135" rpy="0.0 0.0 0.0" />
      <mass value="0.171" />
      <inertia ixx="0.00104844375" ixy="0.0" ixz="0.0" iyy="0.00104844375" iyz="0.0" izz="1.92375e-05" />
    </inertial>
    <visual name="shank_tube">
      <origin xyz="0.0 0.09 -0.135" rpy="0.0 0.0 0.0" />
      <geometry>
        <cylinder radius="0.015" length="0.27" />
      </geometry>
      <material name="shank_tube_material">
        <color rgba="0.15 0.15 0.17 1.0" />
      </material>
    </visual>
    <collision name="foot">
      <origin xyz="0.0 0.09 -0.27" rpy="0.0 0.0 0.0" />
      <geometry>
        <sphere radius="0.02" />
      </geometry>
    </collision>
  </link>
  <joint name="foot_fixed" type="fixed">
    <parent link="shank" />
    <child link="foot" />
    <origin xyz="0.0 0.09 -0.27" rpy="0.0 0.0 0.0" />
  </joint>
  <link name="foot" />
  <joint name="imu_fixed" type="fixed">
    <parent link="body" />
    <child link="imu" />
    <origin xyz="0.0 0.0 0.2" rpy="0.0 0.0 0.0" />
  </joint>
  <link name="imu" />
</robot>
