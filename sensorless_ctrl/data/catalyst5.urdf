<?xml version="1.0"?>
<!--
  Thermo CRS Catalyst-5 (5-DOF), built for sensorless_ctrl from the standard
  Denavit-Hartenberg table and the manufacturer's link parameters (Table 1 of
  Pacheco, Cortes-Vega, Alazki, Actuators 2025, 14(5), 209).
  Every number and modelling choice is explained in urdf/README.md.
  Joint frames are the DH frames: joint i turns about z of frame i-1.
-->
<robot name="catalyst5">
  <link name="base_link">
    <!-- Visual geometry (primitives sized from the DH table) is for viewers only: no inertial effect. -->
    <visual>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.04"/></geometry>
      <material name="dark"><color rgba="0.25 0.25 0.28 1"/></material>
    </visual>
  </link>

  <!-- Joint 1, waist: DH row (q1, d=0.254, a=0, alpha=+pi/2). -->
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="40" velocity="3.67"/>
  </joint>
  <link name="link1">
    <visual>
      <origin xyz="0 0 0.117" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.234"/></geometry>
      <material name="grey"><color rgba="0.55 0.57 0.6 1"/></material>
    </visual>
    <inertial>
      <origin xyz="0 0 0.127" rpy="0 0 0"/>
      <mass value="5.47"/>
      <inertia ixx="0.08822" ixy="0" ixz="0" iyy="0.08822" iyz="0" izz="0.08822"/>
    </inertial>
  </link>

  <!-- Joint 2, shoulder: DH row (q2, d=0, a=0.254, alpha=0). -->
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.254" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="1.9198621771937625" effort="60" velocity="3.67"/>
  </joint>
  <link name="link2">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.1"/></geometry>
      <material name="blue"><color rgba="0.2 0.35 0.65 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.127 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.254"/></geometry>
      <material name="grey"><color rgba="0.55 0.57 0.6 1"/></material>
    </visual>
    <inertial>
      <origin xyz="0.127 0 0" rpy="0 0 0"/>
      <mass value="2.09"/>
      <inertia ixx="0.03370" ixy="0" ixz="0" iyy="0.03370" iyz="0" izz="0.03370"/>
    </inertial>
  </link>

  <!-- Joint 3, elbow: DH row (q3, d=0, a=0.254, alpha=0). -->
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.254 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.6108652381980153" upper="1.5707963267948966" effort="30" velocity="3.67"/>
  </joint>
  <link name="link3">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.08"/></geometry>
      <material name="blue"><color rgba="0.2 0.35 0.65 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.127 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.025" length="0.254"/></geometry>
      <material name="grey"><color rgba="0.55 0.57 0.6 1"/></material>
    </visual>
    <inertial>
      <origin xyz="0.127 0 0" rpy="0 0 0"/>
      <mass value="1.36"/>
      <inertia ixx="0.02193" ixy="0" ixz="0" iyy="0.02193" iyz="0" izz="0.02193"/>
    </inertial>
  </link>

  <!-- Joint 4, wrist pitch: DH row (q4, d=0, a=0, alpha=+pi/2).
       Link 4 runs 0.0508 m along z4, which is -y of this frame. -->
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.254 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.9198621771937625" upper="1.9198621771937625" effort="15" velocity="3.67"/>
  </joint>
  <link name="link4">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.06"/></geometry>
      <material name="blue"><color rgba="0.2 0.35 0.65 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 -0.0254 0" rpy="1.5707963267948966 0 0"/>
      <geometry><box size="0.04 0.04 0.0508"/></geometry>
      <material name="grey"><color rgba="0.55 0.57 0.6 1"/></material>
    </visual>
    <inertial>
      <origin xyz="0 -0.0254 0" rpy="0 0 0"/>
      <mass value="0.006"/>
      <inertia ixx="0.02193" ixy="0" ixz="0" iyy="0.02193" iyz="0" izz="0.02193"/>
    </inertial>
  </link>

  <!-- Joint 5, wrist roll: DH row (q5, d=0.0508, a=0, alpha=0). The joint frame
       is slid 0.0508 m along its own axis z4 to the flange (same axis line). -->
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 -0.0508 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="5" velocity="3.67"/>
  </joint>
  <link name="link5">
    <visual>
      <origin xyz="0 0 0.005" rpy="0 0 0"/>
      <geometry><cylinder radius="0.022" length="0.01"/></geometry>
      <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>
    </visual>
    <inertial>
      <origin xyz="0 0 0.005" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00000039" ixy="0" ixz="0" iyy="0.00000039" iyz="0" izz="0.00000039"/>
    </inertial>
  </link>

  <!-- Tool frame: l5 = 0.01 m along z5, where payloads attach. -->
  <joint name="tool_joint" type="fixed">
    <parent link="link5"/>
    <child link="tool"/>
    <origin xyz="0 0 0.01" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
