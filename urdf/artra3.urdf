<?xml version="1.0"?>
<!--
  artra3: the 3-DOF experimental arm of the paper (ARTRA project, torque-controlled compact
  actuators): two shoulder rotating joints and one elbow rotating joint.

  From the paper (SPEC §4):
    upper arm 0.450 m, forearm 0.600 m (elbow to endpoint);
    actuator: AC servo + built-in harmonic drive, reduction ratio 40, rated output torque
    120 N·m (used as effort limit), mass 3.3 kg, one at each joint;
    gear friction with joint-torque feedback 3.4 % of rated = 4.08 N·m (static, <dynamics friction>);
    six-axis force sensor at the wrist (frame ft_sensor), endpoint (frame tool).

  Chosen here (the paper does not give them) and physically plausible:
    * links are slim aluminium tubes (Ø 60 mm, 2 mm wall): upper arm 1.2 kg, forearm 1.0 kg,
      modelled as uniform rods along +x;
    * the actuators are cylinders r = 50 mm, length 100 mm, 3.3 kg: I_axis = m r²/2 = 0.0041,
      I_perp = m (3r² + L²)/12 = 0.0048 kg·m². The shoulder-yaw actuator is on the fixed base,
      the shoulder-pitch actuator rides on shoulder_link (at the pitch axis), the elbow actuator
      on the far end of the upper arm;
    * wrist flange + force sensor: 0.4 kg at 0.55 m from the elbow; tool flange at 0.60 m;
    * viscous joint friction 1.0 N·m·s/rad (<dynamics damping>);
    * reflected rotor inertia: rotor 2.5e-5 kg·m² × 40² = 0.040 kg·m² per joint. A URDF cannot
      hold it; the simulated plant puts it into model.armature, the controller's model lacks it
      (as on the real arm, whose nominal model came from the CAD of the links);
    * joint limits: yaw ±2.9 rad, shoulder pitch ±2.0 rad, elbow −0.17..2.8 rad (the straight
      elbow, q3 = 0, is inside the range: the workspace-boundary singularity is reachable);
      velocity 3.0 rad/s (motor 3000 rpm / 40 ≈ 7.9 rad/s, derated).
  Composite inertias below are about each link's centre of mass (parallel-axis theorem):
    upper_arm: rod 1.2 kg COM 0.225 + actuator 3.3 kg at 0.45 → m 4.5, COM x 0.39,
               Ixx 0.00588, Iyy 0.0689, Izz 0.0696;
    forearm:   rod 1.0 kg COM 0.30 + sensor 0.4 kg at 0.55 → m 1.4, COM x 0.3714,
               Ixx 0.0012, Iyy 0.0482, Izz 0.0482.
  The 2-DOF vertical-plane arm of the experiment is this arm with shoulder_yaw locked at 0
  (load_robot("artra2")), moving in the world x-z plane.
-->
<robot name="artra3">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.25"/>
      <mass value="8.0"/>
      <inertia ixx="0.2" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.05"/>
    </inertial>
  </link>

  <joint name="shoulder_yaw" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="120" velocity="3.0"/>
    <dynamics damping="1.0" friction="4.08"/>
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
