<?xml version="1.0"?>
<!-- Generated from primitives; see README.md for every dimension, mass and limit. -->
<robot name="rgm6">
  <material name="grey"><color rgba="0.7 0.7 0.72 1"/></material>
  <material name="blue"><color rgba="0.1 0.25 0.55 1"/></material>
  <material name="black"><color rgba="0.1 0.1 0.1 1"/></material>
  <material name="orange"><color rgba="0.9 0.45 0.1 1"/></material>
  <material name="steel"><color rgba="0.55 0.56 0.6 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.0426666666667" rpy="0 0 0"/>
      <mass value="3"/>
      <inertia ixx="6.1798e-03" ixy="0.0000e+00" ixz="0.0000e+00" iyy="6.1798e-03" iyz="0.0000e+00" izz="6.5675e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.006" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.012"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.056" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.088"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.006" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.012"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.056" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.088"/></geometry>
    </collision>
  </link>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0.075 0.0603846153846" rpy="0 0 0"/>
      <mass value="2.6"/>
      <inertia ixx="5.6013e-03" ixy="0.0000e+00" ixz="0.0000e+00" iyy="4.4979e-03" iyz="0.0000e+00" izz="5.1367e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0.075 0.005" rpy="0 0 0"/>
      <geometry><box size="0.11 0.12 0.01"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0.075 0.065" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0 0.075 0.005" rpy="0 0 0"/>
      <geometry><box size="0.11 0.12 0.01"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.075 0.065" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
    </collision>
  </link>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0.291525423729 0.0170338983051 0" rpy="0 0 0"/>
      <mass value="2.95"/>
      <inertia ixx="3.8309e-03" ixy="4.1492e-03" ixz="0.0000e+00" iyy="6.6557e-02" iyz="0.0000e+00" izz="6.7509e-02"/>
    </inertial>
    <visual>
      <origin xyz="0 0.03 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.05" length="0.06"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0.2 0.03 0" rpy="0 1.57079632679 0"/>
      <geometry><cylinder radius="0.04" length="0.3"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0.4 0.0075 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.045" length="0.105"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0 0.03 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.05" length="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.2 0.03 0" rpy="0 1.57079632679 0"/>
      <geometry><cylinder radius="0.04" length="0.3"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.4 0.0075 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.045" length="0.105"/></geometry>
    </collision>
  </link>
  <link name="forearm_link">
    <inertial>
      <origin xyz="0.263414634146 -0.0176829268293 0" rpy="0 0 0"/>
      <mass value="2.05"/>
      <inertia ixx="2.0064e-03" ixy="-1.4488e-03" ixz="0.0000e+00" iyy="3.7758e-02" iyz="0.0000e+00" izz="3.8184e-02"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.025 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.045" length="0.05"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0.18 -0.025 0" rpy="0 1.57079632679 0"/>
      <geometry><cylinder radius="0.035" length="0.27"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0.36 -0.0125 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.04" length="0.095"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0 -0.025 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.045" length="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.18 -0.025 0" rpy="0 1.57079632679 0"/>
      <geometry><cylinder radius="0.035" length="0.27"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.36 -0.0125 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.04" length="0.095"/></geometry>
    </collision>
  </link>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 0.0408947368421 0" rpy="0 0 0"/>
      <mass value="0.95"/>
      <inertia ixx="9.3937e-04" ixy="0.0000e+00" ixz="0.0000e+00" iyy="8.3208e-04" iyz="0.0000e+00" izz="6.8791e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0.006 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.012 0.06"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0.045 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.085"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0 0.006 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.012 0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.045 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.085"/></geometry>
    </collision>
  </link>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0 0.0425" rpy="0 0 0"/>
      <mass value="0.85"/>
      <inertia ixx="7.7208e-04" ixy="0.0000e+00" ixz="0.0000e+00" iyy="5.2063e-04" iyz="0.0000e+00" izz="7.7208e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0425" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.035" length="0.085"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0425" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.035" length="0.085"/></geometry>
    </collision>
  </link>
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0.005 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="2.5640e-05" ixy="0.0000e+00" ixz="0.0000e+00" iyy="4.9612e-05" iyz="0.0000e+00" izz="2.5640e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0.005 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.0315" length="0.01"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.005 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.0315" length="0.01"/></geometry>
    </collision>
  </link>
  <link name="flange">
  </link>
  <link name="ft_sensor">
    <inertial>
      <origin xyz="0 0 -0.0125" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="1.3562e-04" ixy="0.0000e+00" ixz="0.0000e+00" iyy="1.3562e-04" iyz="0.0000e+00" izz="2.4000e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.0125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.025"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.0125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.025"/></geometry>
    </collision>
  </link>
  <link name="bolt_gripper">
    <inertial>
      <origin xyz="0.00505617977528 0 0.0463132022472" rpy="0 0 0"/>
      <mass value="0.89"/>
      <inertia ixx="1.0113e-03" ixy="0.0000e+00" ixz="-1.6591e-05" iyy="1.1852e-03" iyz="0.0000e+00" izz="5.8382e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.005" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.01"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.08"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0.045 0 0.05" rpy="0 0 0"/>
      <geometry><box size="0.03 0.04 0.05"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.09375" rpy="0 0 0"/>
      <geometry><cylinder radius="0.009" length="0.0075"/></geometry>
      <material name="steel"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.1175" rpy="0 0 0"/>
      <geometry><cylinder radius="0.006" length="0.04"/></geometry>
      <material name="steel"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.005" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.01"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.08"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.045 0 0.05" rpy="0 0 0"/>
      <geometry><box size="0.03 0.04 0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.09375" rpy="0 0 0"/>
      <geometry><cylinder radius="0.009" length="0.0075"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.1175" rpy="0 0 0"/>
      <geometry><cylinder radius="0.006" length="0.04"/></geometry>
    </collision>
  </link>
  <link name="bolt_tip">
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265359" upper="3.14159265359" velocity="2" effort="157"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0.135 0.065" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159265359" upper="3.14159265359" velocity="2" effort="157"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0.4 -0.045 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.7" upper="2.7" velocity="2.6" effort="82"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0.36 0.035 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159265359" upper="3.14159265359" velocity="3.2" effort="54"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0.045 0.0425" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265359" upper="3.14159265359" velocity="3.9" effort="28"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.0425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.5" upper="3.5" velocity="3.9" effort="28"/>
  </joint>
  <joint name="flange_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="flange"/>
    <origin xyz="0 0.01 0" rpy="-0.7853981633974483 -1.5707963267948966 -0.7853981633974483"/>
  </joint>
  <joint name="ft_sensor_joint" type="fixed">
    <parent link="flange"/>
    <child link="ft_sensor"/>
    <origin xyz="0 0 0.025" rpy="0 0 0"/>
  </joint>
  <joint name="bolt_gripper_joint" type="fixed">
    <parent link="ft_sensor"/>
    <child link="bolt_gripper"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="bolt_tip_joint" type="fixed">
    <parent link="bolt_gripper"/>
    <child link="bolt_tip"/>
    <origin xyz="0 0 0.1375" rpy="0 0 0"/>
  </joint>
</robot>
