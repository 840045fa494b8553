<?xml version="1.0"?>
<!-- A small generic 4-DoF desk arm on X-series Dynamixel servos (kinematics only), written for
     cernet: base yaw, then three pitch joints; 0.08 m column, 0.15 m upper arm, 0.15 m forearm,
     0.08 m hand.  All joints at 0 = pointing straight up; positive pitch leans forward (+x).
     Base frame "base" (x forward, y left, z up); tip frame "tip".  Limits in radians. -->
<robot name="small_arm">
  <link name="base"/>
  <link name="turret"/>
  <link name="upper_arm"/>
  <link name="forearm"/>
  <link name="hand"/>
  <link name="tip"/>
  <joint name="base_yaw" type="revolute">
    <parent link="base"/>
    <child link="turret"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.617994" upper="2.617994" effort="4" velocity="4.0"/>  <!-- -150 .. 150 deg -->
  </joint>
  <joint name="shoulder_pitch" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.745329" upper="1.745329" effort="4" velocity="4.0"/>  <!-- -100 .. 100 deg -->
  </joint>
  <joint name="elbow_pitch" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.356194" upper="2.356194" effort="4" velocity="4.0"/>  <!-- -135 .. 135 deg -->
  </joint>
  <joint name="wrist_pitch" type="revolute">
    <parent link="forearm"/>
    <child link="hand"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.919862" upper="1.919862" effort="2" velocity="4.0"/>  <!-- -110 .. 110 deg -->
  </joint>
  <joint name="tip_fixed" type="fixed">
    <parent link="hand"/>
    <child link="tip"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
  </joint>
</robot>
