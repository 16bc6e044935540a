<?xml version="1.0"?>
<!-- Default wamqp system: two planar 3R arms (revolute about z) in the task plane.
     Each link is a capsule: its collision cylinder is the capsule segment, with
     hemispherical caps of the same radius (URDF has no capsule primitive). -->
<robot name="wam">
  <link name="world"/>
  <joint name="a_joint1" type="revolute">
    <parent link="world"/>
    <child link="a_link1"/>
    <origin xyz="-0.25 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="40.0" velocity="1.0"/>
  </joint>
  <link name="a_link1">
    <inertial><origin xyz="0.125 0 0"/><mass value="1"/><inertia ixx="1e-4" iyy="0.00530833" izz="0.00530833" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision>
      <origin xyz="0.125 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.25"/></geometry>
    </collision>
  </link>
  <joint name="a_joint2" type="revolute">
    <parent link="a_link1"/>
    <child link="a_link2"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="30.0" velocity="1.0"/>
  </joint>
  <link name="a_link2">
    <inertial><origin xyz="0.1 0 0"/><mass value="0.8"/><inertia ixx="1e-4" iyy="0.00343333" izz="0.00343333" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision>
      <origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.2"/></geometry>
    </collision>
  </link>
  <joint name="a_joint3" type="revolute">
    <parent link="a_link2"/>
    <child link="a_link3"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="20.0" velocity="1.0"/>
  </joint>
  <link name="a_link3">
    <inertial><origin xyz="0.075 0 0"/><mass value="0.6"/><inertia ixx="1e-4" iyy="0.001975" izz="0.001975" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision>
      <origin xyz="0.075 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.15"/></geometry>
    </collision>
  </link>
  <joint name="b_joint1" type="revolute">
    <parent link="world"/>
    <child link="b_link1"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="40.0" velocity="1.0"/>
  </joint>
  <link name="b_link1">
    <inertial><origin xyz="0.125 0 0"/><mass value="1"/><inertia ixx="1e-4" iyy="0.00530833" izz="0.00530833" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision>
      <origin xyz="0.125 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.25"/></geometry>
    </collision>
  </link>
  <joint name="b_joint2" type="revolute">
    <parent link="b_link1"/>
    <child link="b_link2"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="30.0" velocity="1.0"/>
  </joint>
  <link name="b_link2">
    <inertial><origin xyz="0.1 0 0"/><mass value="0.8"/><inertia ixx="1e-4" iyy="0.00343333" izz="0.00343333" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision>
      <origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.2"/></geometry>
    </collision>
  </link>
  <joint name="b_joint3" type="revolute">
    <parent link="b_link2"/>
    <child link="b_link3"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="20.0" velocity="1.0"/>
  </joint>
  <link name="b_link3">
    <inertial><origin xyz="0.075 0 0"/><mass value="0.6"/><inertia ixx="1e-4" iyy="0.001975" izz="0.001975" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision>
      <origin xyz="0.075 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.15"/></geometry>
    </collision>
  </link>
</robot>
