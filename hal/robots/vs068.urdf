<?xml version="1.0"?>
<!--
  DENSO VS-068 (VS-G series, 710 mm reach), kinematics only: links, joints, origins, axes,
  limits. No meshes, no inertials.

  Sources of the numbers:
  - Lengths: DENSO's published arm dimensions of the VS-068, as tabulated in modified DH form
    by the robotkinematicscatalogue project (SaltworkerMLU/robotkinematicscatalogue, class
    Denso_VS_068): base to J2 0.395 m, J1-J2 offset 0.030 m, upper arm 0.340 m, elbow offset
    0.020 m, forearm 0.340 m, J5 to flange 0.080 m. DENSO's own ROS packages
    (DENSORobot/denso_robot_ros, denso_robot_ros2) ship only the VS-060 description; other
    models' descriptions are generated from a controller by their installer script, so there
    is no vendor URDF of this model to read.
  - Frames and position limits: those of this project's hal::kinematics (zero configuration
    "candle", every link vertical; J2, J3, J5 about +y). Position limits as there; DENSO's
    table in the catalogue gives J3 up to +135 deg where the project (and the community URDF
    it came from) has +152 deg: config can tighten it (RobotDescription::tighten).
  - Velocity limits: this project's conservative assumptions (about 60 % of catalogue speeds
    of the class), not vendor data. Effort limits: not published, so not given.

  The split of the 0.395 m base-to-J2 height between the J1 and J2 origins does not change
  forward kinematics; it is all on J2 here, as in hal::kinematics.
-->
<robot name="vs068">
  <link name="base_link"/>
  <link name="J1"/>
  <link name="J2"/>
  <link name="J3"/>
  <link name="J4"/>
  <link name="J5"/>
  <link name="J6"/>
  <link name="flange"/>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="J1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="3.0"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="J1"/>
    <child link="J2"/>
    <origin xyz="0.030 0 0.395" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.7453292519943295" upper="2.356194490192345" velocity="3.0"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="J2"/>
    <child link="J3"/>
    <origin xyz="0 0 0.340" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.652900463031381" velocity="3.5"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="J3"/>
    <child link="J4"/>
    <origin xyz="-0.020 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.71238898038469" upper="4.71238898038469" velocity="4.5"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="J4"/>
    <child link="J5"/>
    <origin xyz="0 0 0.340" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="4.5"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="J5"/>
    <child link="J6"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="7.0"/>
  </joint>
  <!-- J5 axis to the mounting face of the flange. -->
  <joint name="joint_6-flange" type="fixed">
    <parent link="J6"/>
    <child link="flange"/>
    <origin xyz="0 0 0.080" rpy="0 0 0"/>
  </joint>
</robot>
