<?xml version="1.0"?>
<!--
  DENSO VS-068 (VS-G series, 710 mm reach), kinematics only: links, joints, origins, axes,
  limits. No meshes, no inertials.

  Sources of the numbers:
  - Origins, axes and position limits: DENSO's own description of the arm,
    denso_robot_descriptions/vs068_description/vs068.urdf in DENSORobot/denso_robot_ros
    (read at commit e04e9dc). Base to J2 0.395 m (DENSO splits it 0.1975 + 0.1975 over J1 and
    J2; the split does not change forward kinematics and is all on J2 here), J1-J2 offset
    0.030 m, upper arm 0.340 m, elbow offset 0.020 m, elbow to wrist 0.340 m (DENSO: 0.197 to
    J4, 0.143 to J5), J5 to the flange 0.080 m. Position limits as DENSO's: J1 +-170, J2
    -100..+135, J3 -120..+153, J4 +-270, J5 +-120, J6 +-360 deg. DENSO's file places joint_6's
    origin at the flange; here joint_6 turns at the wrist centre and a fixed joint carries the
    0.080 m, which gives the same flange frame for every joint vector.
  - Velocity limits: this project's conservative assumptions (about 60 % of catalogue speeds
    of the class), not vendor data; DENSO's file writes 1 as a placeholder for every velocity
    and effort. Effort limits: not published, so not given.
  - The frames: zero configuration "candle", every link vertical; J2, J3, J5 about +y, as in
    DENSO's file.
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
    <limit lower="-2.0943951023931953" upper="2.670353755551324" velocity="3.5"/>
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
