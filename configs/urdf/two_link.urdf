<?xml version="1.0"?>
<!--
  The planar two-link arm of configs/two_link_sim.toml ([[plant.links]]) as a URDF,
  matching arm_model.TwoLink exactly:

  * world z is up and the arm moves in the x-z plane; both joints turn about -y, so
    q = 0 points a link along +x and a positive angle raises it toward +z
    (TwoLink's counter-clockwise q in its x-y plane, whose "y" is this file's z);
  * gravity acts along -z (UrdfArm's default gravity_axis), TwoLink's -y;
  * each centre of mass sits `com` from its joint at `com_angle_deg` counter-clockwise
    off the link axis: (com cos d, 0, com sin d) in the link frame;
  * the inertia about the centre of mass normal to the plane is iyy (ixx, izz only
    carry reaction moments the planar dynamics never see; chosen for a thin bar);
  * the tip frame "tip" is the forearm's tip, (length, 0, 0): TwoLink.with_tip_mass
    puts its point mass there, UrdfArm.with_tip_mass too;
  * task space: UrdfArm(task_axes="xz") gives TwoLink's tip_position (x, y).

  Joint names are the config's [[joints]] names. Damping/friction are the config's
  viscous/coulomb values (UrdfArm takes them from here unless given explicitly).
  Limits: +-pi, 10 rad/s, the config's torque_limit.
-->
<robot name="two_link">
  <link name="base_link"/>

  <joint name="shoulder" type="revolute">
    <parent link="base_link"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="10.0" effort="12.0"/>
    <dynamics damping="0.05" friction="0.05"/>
  </joint>

  <link name="upper_arm">
    <!-- mass 1.0 kg, length 0.30 m, com 0.15 m at 0 deg, inertia 0.0075 kg m^2 -->
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0075" iyz="0" izz="0.0075"/>
    </inertial>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="10.0" effort="6.0"/>
    <dynamics damping="0.04" friction="0.04"/>
  </joint>

  <link name="forearm">
    <!-- mass 0.8 kg, length 0.25 m, com 0.12 m at 5 deg: (0.12 cos 5deg, 0, 0.12 sin 5deg) -->
    <inertial>
      <origin xyz="0.11954336377100946 0 0.010458689129718981" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0042" iyz="0" izz="0.0042"/>
    </inertial>
  </link>

  <joint name="tip_joint" type="fixed">
    <parent link="forearm"/>
    <child link="tip"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/>
  </joint>

  <link name="tip"/>
</robot>
