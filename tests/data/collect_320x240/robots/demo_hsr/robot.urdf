<?xml version="1.0"?>
<!-- rslos3d demo robot: an HSR-like mobile manipulator built from primitives (no mesh files).
     Frames follow ROS: x forward, y left, z up; metres and radians. The head camera link
     head_rgbd_sensor_link is a body frame (x forward); calib/demo_head_camera.json adds the
     optical rotation. Two-tone like the HSR: dark grey and off-white. -->
<robot name="demo_hsr">
  <material name="dark"><color rgba="0.13 0.13 0.14 1"/></material>
  <material name="light"><color rgba="0.88 0.88 0.86 1"/></material>
  <material name="grey"><color rgba="0.45 0.46 0.48 1"/></material>

  <link name="base_link">
    <visual><origin xyz="0 0 0.12"/><geometry><cylinder radius="0.21" length="0.22"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.245"/><geometry><cylinder radius="0.2" length="0.03"/></geometry><material name="light"/></visual>
    <visual><origin xyz="0.16 0 0.035"/><geometry><sphere radius="0.035"/></geometry><material name="grey"/></visual>
  </link>

  <joint name="torso_fixed_joint" type="fixed">
    <parent link="base_link"/><child link="torso_link"/><origin xyz="-0.04 0 0.26"/>
  </joint>
  <link name="torso_link">
    <visual><origin xyz="0 0 0.47"/><geometry><box size="0.12 0.14 0.94"/></geometry><material name="light"/></visual>
    <visual><origin xyz="0.061 0 0.47"/><geometry><box size="0.004 0.06 0.8"/></geometry><material name="dark"/></visual>
  </link>

  <joint name="head_pan_joint" type="revolute">
    <parent link="torso_link"/><child link="head_pan_link"/><origin xyz="0 0 0.96"/><axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="1.7" effort="10" velocity="1"/>
  </joint>
  <link name="head_pan_link">
    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.045" length="0.04"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="head_tilt_joint" type="revolute">
    <parent link="head_pan_link"/><child link="head_tilt_link"/><origin xyz="0 0 0.08"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.2" effort="10" velocity="1"/>
  </joint>
  <link name="head_tilt_link">
    <visual><origin xyz="0 0 0"/><geometry><box size="0.12 0.22 0.1"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0.0 0 0.065"/><geometry><box size="0.1 0.18 0.03"/></geometry><material name="light"/></visual>
  </link>
  <joint name="head_rgbd_sensor_joint" type="fixed">
    <parent link="head_tilt_link"/><child link="head_rgbd_sensor_link"/><origin xyz="0.07 0 0.0"/>
  </joint>
  <link name="head_rgbd_sensor_link">
    <visual><origin xyz="-0.006 0 0"/><geometry><box size="0.004 0.16 0.035"/></geometry><material name="grey"/></visual>
  </link>

  <joint name="arm_lift_joint" type="prismatic">
    <parent link="base_link"/><child link="arm_lift_link"/><origin xyz="0.07 0 0.34"/><axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.45" effort="100" velocity="0.2"/>
  </joint>
  <link name="arm_lift_link">
    <visual><origin xyz="0 0 0"/><geometry><box size="0.08 0.16 0.1"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="arm_flex_joint" type="revolute">
    <parent link="arm_lift_link"/><child link="arm_flex_link"/><origin xyz="0.08 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.3" upper="2.6" effort="100" velocity="1"/>
  </joint>
  <link name="arm_flex_link">
    <visual><origin xyz="0 0 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.055" length="0.1"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.15"/><geometry><box size="0.08 0.09 0.26"/></geometry><material name="light"/></visual>
  </link>
  <joint name="arm_roll_joint" type="revolute">
    <parent link="arm_flex_link"/><child link="arm_roll_link"/><origin xyz="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-1.6" upper="1.6" effort="100" velocity="1"/>
  </joint>
  <link name="arm_roll_link">
    <visual><origin xyz="0 0 0.0"/><geometry><cylinder radius="0.04" length="0.06"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="elbow_flex_joint" type="revolute">
    <parent link="arm_roll_link"/><child link="elbow_flex_link"/><origin xyz="0 0 0.05"/><axis xyz="0 1 0"/>
    <limit lower="-2.2" upper="2.2" effort="100" velocity="1"/>
  </joint>
  <link name="elbow_flex_link">
    <visual><origin xyz="0 0 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.045" length="0.09"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.13"/><geometry><cylinder radius="0.038" length="0.22"/></geometry><material name="light"/></visual>
  </link>
  <joint name="wrist_flex_joint" type="revolute">
    <parent link="elbow_flex_link"/><child link="wrist_flex_link"/><origin xyz="0 0 0.26"/><axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1.8" effort="10" velocity="1"/>
  </joint>
  <link name="wrist_flex_link">
    <visual><origin xyz="0 0 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.04" length="0.085"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="wrist_roll_joint" type="revolute">
    <parent link="wrist_flex_link"/><child link="wrist_roll_link"/><origin xyz="0 0 0.045"/><axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="10" velocity="1"/>
  </joint>
  <link name="wrist_roll_link">
    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.036" length="0.04"/></geometry><material name="light"/></visual>
  </link>
  <joint name="hand_palm_joint" type="fixed">
    <parent link="wrist_roll_link"/><child link="hand_palm_link"/><origin xyz="0 0 0.06"/>
  </joint>
  <link name="hand_palm_link">
    <visual><origin xyz="0 0 -0.005"/><geometry><box size="0.06 0.13 0.03"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0.031 0 -0.005"/><geometry><box size="0.003 0.09 0.02"/></geometry><material name="light"/></visual>
  </link>
  <joint name="hand_l_finger_joint" type="prismatic">
    <parent link="hand_palm_link"/><child link="hand_l_finger_link"/><origin xyz="0 0.01 0.01"/><axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.05" effort="10" velocity="0.1"/>
  </joint>
  <link name="hand_l_finger_link">
    <visual><origin xyz="0 0.008 0.045"/><geometry><box size="0.03 0.016 0.09"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0.0 0.055"/><geometry><box size="0.026 0.003 0.06"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="hand_r_finger_joint" type="prismatic">
    <parent link="hand_palm_link"/><child link="hand_r_finger_link"/><origin xyz="0 -0.01 0.01"/><axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="0.05" effort="10" velocity="0.1"/>
    <mimic joint="hand_l_finger_joint" multiplier="1" offset="0"/>
  </joint>
  <link name="hand_r_finger_link">
    <visual><origin xyz="0 -0.008 0.045"/><geometry><box size="0.03 0.016 0.09"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0.0 0.055"/><geometry><box size="0.026 0.003 0.06"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="hand_grasp_joint" type="fixed">
    <parent link="hand_palm_link"/><child link="hand_grasp_link"/><origin xyz="0 0 0.075"/>
  </joint>
  <link name="hand_grasp_link"/>
</robot>
