<?xml version="1.0"?>
<!-- Baxter right arm, torso fixed to the world, written by fbl-drake from the numbers of
     the public pre-calibrated Baxter description (docs/arm.md). SI units. No meshes and
     no collision geometry: the learning problem needs only kinematics and inertias.
     The small sensor and helper links (0.00094542 kg each) are left out. -->
<robot name="baxter_right_arm">
  <link name="world"/>
  <link name="torso"/>
  <link name="right_arm_mount"/>
  <joint name="torso_weld" type="fixed"><parent link="world"/><child link="torso"/>
    <origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <joint name="right_torso_arm_mount" type="fixed"><parent link="torso"/><child link="right_arm_mount"/>
    <origin xyz="0.024645 -0.219645 0.118588" rpy="0 0 -0.7854"/></joint>
  <link name="right_upper_shoulder">
    <inertial>
      <origin xyz="0.01783 0.00086 0.19127" rpy="0 0 0"/>
      <mass value="5.70044"/>
      <inertia ixx="0.04709102262" ixy="0.00012787556" ixz="0.00614870039" iyy="0.03766976455" iyz="0.00078086899" izz="0.03595988478"/>
    </inertial>
  </link>
  <link name="right_lower_shoulder">
    <inertial>
      <origin xyz="0.06845 0.00269 -0.00529" rpy="0 0 0"/>
      <mass value="3.22698"/>
      <inertia ixx="0.01175209419" ixy="-0.00030096398" ixz="0.00207675762" iyy="0.0278859752" iyz="-0.00018821993" izz="0.02078749298"/>
    </inertial>
  </link>
  <link name="right_upper_elbow">
    <inertial>
      <origin xyz="-0.00276 0.00132 0.18086" rpy="0 0 0"/>
      <mass value="4.31272"/>
      <inertia ixx="0.02661733557" ixy="0.00029270634" ixz="0.00392189887" iyy="0.02844355207" iyz="0.0010838933" izz="0.01248008322"/>
    </inertial>
  </link>
  <link name="right_lower_elbow">
    <inertial>
      <origin xyz="0.02611 0.00159 -0.01117" rpy="0 0 0"/>
      <mass value="2.07206"/>
      <inertia ixx="0.00711582686" ixy="0.00036036173" ixz="0.0007459496" iyy="0.01318227876" iyz="-0.00019663418" izz="0.00926852064"/>
    </inertial>
  </link>
  <link name="right_upper_forearm">
    <inertial>
      <origin xyz="-0.00168 0.0046 0.13952" rpy="0 0 0"/>
      <mass value="2.24665"/>
      <inertia ixx="0.01667742825" ixy="0.00018403705" ixz="0.00018657629" iyy="0.01675457264" iyz="-0.00064732352" izz="0.0037463115"/>
    </inertial>
  </link>
  <link name="right_lower_forearm">
    <inertial>
      <origin xyz="0.06041 0.00697 0.006" rpy="0 0 0"/>
      <mass value="1.60979"/>
      <inertia ixx="0.00387607152" ixy="-0.00044384784" ixz="-0.00021115038" iyy="0.00700537914" iyz="0.00015348067" izz="0.0055275524"/>
    </inertial>
  </link>
  <link name="right_wrist">
    <inertial>
      <origin xyz="0.00198 0.00125 0.01855" rpy="0 0 0"/>
      <mass value="0.35093"/>
      <inertia ixx="0.00025289155" ixy="5.75311e-06" ixz="-1.59345e-06" iyy="0.0002688601" iyz="-5.19818e-06" izz="0.0003074118"/>
    </inertial>
  </link>
  <link name="right_hand">
    <inertial>
      <origin xyz="0.01093 0.00042 -0.01532" rpy="0 0 0"/>
      <mass value="0.19125"/>
      <inertia ixx="0.00017588" ixy="1.47073e-06" ixz="2.43633e-05" iyy="0.00021166377" iyz="1.72689e-06" izz="0.00023745397"/>
    </inertial>
  </link>
  <joint name="right_s0" type="revolute">
    <parent link="right_arm_mount"/><child link="right_upper_shoulder"/>
    <origin xyz="0.055695 0.0 0.011038" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.70168" upper="1.70168" effort="60.0" velocity="2.5"/>
    <dynamics damping="0.7" friction="0"/>
  </joint>
  <joint name="right_s1" type="revolute">
    <parent link="right_upper_shoulder"/><child link="right_lower_shoulder"/>
    <origin xyz="0.069 0.0 0.27035" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.147" upper="1.047" effort="60.0" velocity="2.5"/>
    <dynamics damping="0.7" friction="0"/>
  </joint>
  <joint name="right_e0" type="revolute">
    <parent link="right_lower_shoulder"/><child link="right_upper_elbow"/>
    <origin xyz="0.102 0.0 0.0" rpy="1.5707963267948966 0 1.5707963267948966"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05418" upper="3.05418" effort="60.0" velocity="2.5"/>
    <dynamics damping="0.7" friction="0"/>
  </joint>
  <joint name="right_e1" type="revolute">
    <parent link="right_upper_elbow"/><child link="right_lower_elbow"/>
    <origin xyz="0.069 0.0 0.26242" rpy="-1.5707963267948966 -1.5707963267948966 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.05" upper="2.618" effort="60.0" velocity="2.5"/>
    <dynamics damping="0.7" friction="0"/>
  </joint>
  <joint name="right_w0" type="revolute">
    <parent link="right_lower_elbow"/><child link="right_upper_forearm"/>
    <origin xyz="0.10359 0.0 0.0" rpy="1.5707963267948966 0 1.5707963267948966"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.059" upper="3.059" effort="20.0" velocity="5.0"/>
    <dynamics damping="0.7" friction="0"/>
  </joint>
  <joint name="right_w1" type="revolute">
    <parent link="right_upper_forearm"/><child link="right_lower_forearm"/>
    <origin xyz="0.01 0.0 0.2707" rpy="-1.5707963267948966 -1.5707963267948966 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5708" upper="2.094" effort="20.0" velocity="5.0"/>
    <dynamics damping="0.7" friction="0"/>
  </joint>
  <joint name="right_w2" type="revolute">
    <parent link="right_lower_forearm"/><child link="right_wrist"/>
    <origin xyz="0.115975 0.0 0.0" rpy="1.5707963267948966 0 1.5707963267948966"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.059" upper="3.059" effort="20.0" velocity="5.0"/>
    <dynamics damping="0.7" friction="0"/>
  </joint>
  <joint name="right_hand" type="fixed"><parent link="right_wrist"/><child link="right_hand"/>
    <origin xyz="0 0 0.11355" rpy="0 0 0"/></joint>
  <transmission name="right_s0_transmission" type="SimpleTransmission">
    <joint name="right_s0"/><actuator name="right_s0_motor"/>
  </transmission>
  <transmission name="right_s1_transmission" type="SimpleTransmission">
    <joint name="right_s1"/><actuator name="right_s1_motor"/>
  </transmission>
  <transmission name="right_e0_transmission" type="SimpleTransmission">
    <joint name="right_e0"/><actuator name="right_e0_motor"/>
  </transmission>
  <transmission name="right_e1_transmission" type="SimpleTransmission">
    <joint name="right_e1"/><actuator name="right_e1_motor"/>
  </transmission>
  <transmission name="right_w0_transmission" type="SimpleTransmission">
    <joint name="right_w0"/><actuator name="right_w0_motor"/>
  </transmission>
  <transmission name="right_w1_transmission" type="SimpleTransmission">
    <joint name="right_w1"/><actuator name="right_w1_motor"/>
  </transmission>
  <transmission name="right_w2_transmission" type="SimpleTransmission">
    <joint name="right_w2"/><actuator name="right_w2_motor"/>
  </transmission>
</robot>
