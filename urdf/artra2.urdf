<?xml version="1.0"?>
<!--
  artra2: the 2-DOF vertical-plane arm of the paper's experiment (SPEC §4, §3.2 of the paper):
  the ARTRA arm of artra3.urdf with one shoulder joint (shoulder_yaw) fixed at 0, so that the
  shoulder pitch and the elbow move the endpoint in the world x-z plane.

  Every link, mass, inertia, limit and friction value is the one of artra3.urdf (documented
  there); the only change is shoulder_yaw: type "fixed" instead of "revolute". The file is
  therefore the same model as load_robot("artra2") (artra3.urdf with shoulder_yaw locked at 0),
  which tests/test_variants.py checks on M(q), g(q) and the endpoint placement.

  Load it with load_urdf("urdf/artra2.urdf", frame="tool", sensor_frame="ft_sensor").
-->
<robot name="artra2">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.25"/>
      <mass value="8.0"/>
      <inertia ixx="0.2" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.05"/>
    </inertial>
  </link>

  <!-- shoulder yaw fixed at 0 (the experiment's locked shoulder joint) -->
  <joint name="shoulder_yaw" type="fixed">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/>
  </joint>

  <!-- shoulder bracket (0.5 kg) + shoulder-pitch actuator (3.3 kg, axis along y) -->
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0.1"/>
      <mass value="3.8"/>
      <inertia ixx="0.0055" ixy="0" ixz="0" iyy="0.0046" iyz="0" izz="0.0055"/>
    </inertial>
  </link>

  <joint name="shoulder_pitch" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="120" velocity="3.0"/>
    <dynamics damping="1.0" friction="4.08"/>
  </joint>

  <link name="upper_arm">
    <inertial>
      <origin xyz="0.39 0 0"/>
      <mass value="4.5"/>
      <inertia ixx="0.00588" ixy="0" ixz="0" iyy="0.0689" iyz="0" izz="0.0696"/>
    </inertial>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.45 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.17" upper="2.8" effort="120" velocity="3.0"/>
    <dynamics damping="1.0" friction="4.08"/>
  </joint>

  <link name="forearm">
    <inertial>
      <origin xyz="0.3714 0 0"/>
      <mass value="1.4"/>
      <inertia ixx="0.0012" ixy="0" ixz="0" iyy="0.0482" iyz="0" izz="0.0482"/>
    </inertial>
  </link>

  <!-- six-axis force sensor at the wrist; its frame is aligned with the forearm -->
  <joint name="ft_sensor_joint" type="fixed">
    <parent link="forearm"/>
    <child link="ft_sensor"/>
    <origin xyz="0.55 0 0" rpy="0 0 0"/>
  </joint>
  <link name="ft_sensor"/>

  <!-- the endpoint (control point), 0.60 m from the elbow -->
  <joint name="tool_joint" type="fixed">
    <parent link="ft_sensor"/>
    <child link="tool"/>
    <origin xyz="0.05 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
