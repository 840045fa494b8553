<?xml version="1.0"?>
<!-- Reachy 2021 left arm, kinematics only: written for cernet from the joint table of
     Pollen Robotics' Reachy 2021 (checked against their URDF, tests/test_kinematics.py): base frame torso (x forward, y left, z up, origin between the
     shoulders), tip frame left_tip, every joint origin with rpy 0, limits in radians.
     Velocity limits are nominal (IK does not enforce them; the simulator has its own). -->
<robot name="reachy2021_left_arm">
  <link name="torso"/>
  <link name="l_shoulder"/>
  <link name="l_shoulder_x"/>
  <link name="l_upper_arm"/>
  <link name="l_forearm"/>
  <link name="l_wrist"/>
  <link name="l_wrist2hand"/>
  <link name="l_gripper_thumb"/>
  <link name="left_tip"/>
  <joint name="l_shoulder_pitch" type="revolute">
    <parent link="torso"/>
    <child link="l_shoulder"/>
    <origin xyz="0 0.19 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.617994" upper="1.570796" effort="10" velocity="3.0"/>  <!-- -150 .. 90 deg -->
  </joint>
  <joint name="l_shoulder_roll" type="revolute">
    <parent link="l_shoulder"/>
    <child link="l_shoulder_x"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.174533" upper="3.141593" effort="10" velocity="3.0"/>  <!-- -10 .. 180 deg -->
  </joint>
  <joint name="l_arm_yaw" type="revolute">
    <parent link="l_shoulder_x"/>
    <child link="l_upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.570796" upper="1.570796" effort="10" velocity="3.0"/>  <!-- -90 .. 90 deg -->
  </joint>
  <joint name="l_elbow_pitch" type="revolute">
    <parent link="l_upper_arm"/>
    <child link="l_forearm"/>
    <origin xyz="0 0 -0.28" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.181662" upper="0.000000" effort="10" velocity="3.0"/>  <!-- -125 .. 0 deg -->
  </joint>
  <joint name="l_forearm_yaw" type="revolute">
    <parent link="l_forearm"/>
    <child link="l_wrist"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.745329" upper="1.745329" effort="10" velocity="3.0"/>  <!-- -100 .. 100 deg -->
  </joint>
  <joint name="l_wrist_pitch" type="revolute">
    <parent link="l_wrist"/>
    <child link="l_wrist2hand"/>
    <origin xyz="0 0 -0.25" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.785398" upper="0.785398" effort="10" velocity="3.0"/>  <!-- -45 .. 45 deg -->
  </joint>
  <joint name="l_wrist_roll" type="revolute">
    <parent link="l_wrist2hand"/>
    <child link="l_gripper_thumb"/>
    <origin xyz="0 0 -0.0325" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.785398" upper="0.785398" effort="10" velocity="3.0"/>  <!-- -45 .. 45 deg -->
  </joint>
  <joint name="l_tip" type="fixed">
    <parent link="l_gripper_thumb"/>
    <child link="left_tip"/>
    <origin xyz="0 0.012 -0.085" rpy="0 0 0"/>
  </joint>
</robot>
