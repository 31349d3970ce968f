<?xml version="1.0"?>
<!-- A 7-DOF arm (axes z y z y z y z, an anthropomorphic chain) for the tests: tube links with
     solid-cylinder inertias about each centre of mass and small products of inertia.
     The numbers are set by hand; this is not a shipped arm. -->
<robot name="arm7">
  <link name="base_link">
    <inertial><origin xyz="0 0 0.03"/><mass value="2.0"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.005"/></inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.080" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" velocity="2.5" effort="20.0"/>
    <dynamics damping="0.1" friction="0.12"/>
  </joint>
  <link name="link1">
    <inertial><origin xyz="0.003 0.001 0.05"/><mass value="1.2"/>
      <inertia ixx="0.001270" ixy="0.000010" ixz="-0.000000" iyy="0.001295" iyz="0.000000" izz="0.000540"/></inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.100" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" velocity="2.5" effort="30.0"/>
    <dynamics damping="0.12" friction="0.15"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="0.004 -0.002 0.11"/><mass value="1.0"/>
      <inertia ixx="0.004258" ixy="0.000020" ixz="-0.000020" iyy="0.004344" iyz="0.000010" izz="0.000450"/></inertial>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 0 0.220" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" velocity="3.0" effort="12.0"/>
    <dynamics damping="0.06" friction="0.08"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="0.001 0.002 0.03"/><mass value="0.6"/>
      <inertia ixx="0.000315" ixy="0.000030" ixz="-0.000040" iyy="0.000321" iyz="0.000000" izz="0.000270"/></inertial>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0 0 0.060" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.2" upper="2.2" velocity="3.0" effort="12.0"/>
    <dynamics damping="0.06" friction="0.08"/>
  </joint>
  <link name="link4">
    <inertial><origin xyz="-0.003 0.002 0.1"/><mass value="0.7"/>
      <inertia ixx="0.002491" ixy="0.000040" ixz="-0.000000" iyy="0.002541" iyz="0.000010" izz="0.000315"/></inertial>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0 0 0.200" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" velocity="3.5" effort="4.0"/>
    <dynamics damping="0.02" friction="0.03"/>
  </joint>
  <link name="link5">
    <inertial><origin xyz="0.002 -0.001 0.025"/><mass value="0.4"/>
      <inertia ixx="0.000173" ixy="0.000050" ixz="-0.000020" iyy="0.000177" iyz="0.000000" izz="0.000180"/></inertial>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0.050" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" velocity="3.5" effort="4.0"/>
    <dynamics damping="0.02" friction="0.03"/>
  </joint>
  <link name="link6">
    <inertial><origin xyz="0.001 0.001 0.03"/><mass value="0.3"/>
      <inertia ixx="0.000158" ixy="0.000060" ixz="-0.000040" iyy="0.000161" iyz="0.000010" izz="0.000135"/></inertial>
  </link>
  <joint name="joint7" type="revolute">
    <parent link="link6"/><child link="link7"/>
    <origin xyz="0 0 0.060" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" velocity="4.0" effort="2.0"/>
    <dynamics damping="0.01" friction="0.01"/>
  </joint>
  <link name="link7">
    <inertial><origin xyz="0.0 0.001 0.015"/><mass value="0.15"/>
      <inertia ixx="0.000045" ixy="0.000070" ixz="-0.000000" iyy="0.000046" iyz="0.000000" izz="0.000067"/></inertial>
  </link>
  <joint name="tool0_joint" type="fixed">
    <parent link="link7"/><child link="tool0"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>
