<?xml version="1.0"?>
<!--
  The three-joint experiment arm of Guo, Wei, Shi, Processes 2025, Section 7.
  Given by the paper: link masses 2.5, 2.9, 1.27 kg and lengths 118, 220, 240 mm.
  ASSUMED (the paper gives no more): joint 1 turns about the vertical z axis at the base and link 1
  (118 mm) is vertical; joints 2 and 3 pitch about y, and links 2 and 3 lie along x at q = 0.
  Each link is a uniform solid cylinder of radius 25 mm with its centre of mass at mid-length:
  I_axial = m r^2 / 2, I_transverse = m (3 r^2 + L^2) / 12.
  Joint limits, effort and velocity limits are assumed (a desktop arm with geared motors).
  Armature and friction are assumed in paper_3joint.toml.
-->
<robot name="paper_3joint">
  <link name="base_link">
    <visual>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.04"/></geometry>
    </visual>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="40" velocity="3"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.059" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.00329146" ixy="0" ixz="0" iyy="0.00329146" iyz="0" izz="0.00078125"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.059" rpy="0 0 0"/>
      <geometry><cylinder radius="0.025" length="0.118"/></geometry>
    </visual>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.118" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="40" velocity="3"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.11 0 0" rpy="0 0 0"/>
      <mass value="2.9"/>
      <inertia ixx="0.00090625" ixy="0" ixz="0" iyy="0.0121498" iyz="0" izz="0.0121498"/>
    </inertial>
    <visual>
      <origin xyz="0.11 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.025" length="0.22"/></geometry>
    </visual>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.22 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="20" velocity="3"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.12 0 0" rpy="0 0 0"/>
      <mass value="1.27"/>
      <inertia ixx="0.000396875" ixy="0" ixz="0" iyy="0.00629444" iyz="0" izz="0.00629444"/>
    </inertial>
    <visual>
      <origin xyz="0.12 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.02" length="0.24"/></geometry>
    </visual>
  </link>
</robot>
