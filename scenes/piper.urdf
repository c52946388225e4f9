<?xml version="1.0"?>
<!--
  AgileX Piper arm with its stock two-finger gripper, for the simulator and the kinematics in torl-hw.

  Joints follow the vendor's "URDF-new" (Piper_ros src/robot_description/piper_description/urdf/
  piper_description.urdf, see docs/piper.md §3.3) exactly: origins, axes, limits, efforts and
  velocities. With these joints the link6 frame equals the SDK modified-DH flange frame (dh_is_offset = 1);
  torl-hw's test `urdf_fk_matches_sdk_dh_table` checks that.

  Everything else is ours and written fresh (the vendor file uses meshes):
  - Collision shapes are primitives (box / cylinder) that roughly cover each link along the real geometry;
    each <visual> equals its <collision>.
  - Inertials are the solid box / cylinder of the collision shape with the given mass, centred on it
    (principal axes along the shape's axes). Masses in kg.
  - Finger boxes leave the innermost 4 mm of each finger (finger-local z in [0, 0.004]) free: the simulator
    puts the tactile pad there. The pad's inner face (finger-local z = 0) is the finger's contact face.
  - `tcp` is the grasp centre between the pads (fixed joint `joint_tcp`).
-->
<robot name="piper">

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.00103333" ixy="0" ixz="0" iyy="0.00103333" iyz="0" izz="0.00125"/>
    </inertial>
    <!-- base housing, up to z = 0.07 (below the upper arm in the folded zero pose) -->
    <visual>
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.07"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.07"/></geometry>
    </collision>
  </link>

  <link name="link1">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.7"/>
      <inertia ixx="0.000937708" ixy="0" ixz="0" iyy="0.00070875" iyz="0" izz="0.000937708"/>
    </inertial>
    <!-- shoulder housing around the joint2 axis (link1 +y) -->
    <visual>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.045" length="0.1"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.045" length="0.1"/></geometry>
    </collision>
  </link>

  <link name="link2">
    <inertial>
      <origin xyz="0.1425 0 0" rpy="0 0 0"/>
      <mass value="1.1"/>
      <inertia ixx="0.000559167" ixy="0" ixz="0" iyy="0.0103125" iyz="0" izz="0.0102117"/>
    </inertial>
    <!-- upper arm: joint2 (origin) to joint3 (x = 0.28503), 22.5 mm beyond each -->
    <visual>
      <origin xyz="0.1425 0 0" rpy="0 0 0"/>
      <geometry><box size="0.33 0.05 0.06"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.1425 0 0" rpy="0 0 0"/>
      <geometry><box size="0.33 0.05 0.06"/></geometry>
    </collision>
  </link>

  <link name="link3">
    <inertial>
      <origin xyz="-0.008079 -0.092147 0" rpy="0 0 -0.087449"/>
      <mass value="0.55"/>
      <inertia ixx="0.00286573" ixy="0" ixz="0" iyy="0.000229167" iyz="0" izz="0.00286573"/>
    </inertial>
    <!-- forearm: from 30 mm behind joint3 (origin) along the direction to joint4 (-0.021984, -0.25075, 0),
         stopping 37 mm short of joint4 where the wrist housing (link4) begins -->
    <visual>
      <origin xyz="-0.008079 -0.092147 0" rpy="0 0 -0.087449"/>
      <geometry><box size="0.05 0.245 0.05"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.008079 -0.092147 0" rpy="0 0 -0.087449"/>
      <geometry><box size="0.05 0.245 0.05"/></geometry>
    </collision>
  </link>

  <link name="link4">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.000221667" ixy="0" ixz="0" iyy="0.0001575" iyz="0" izz="0.000221667"/>
    </inertial>
    <!-- wrist housing around the joint5 axis (link4 +y) -->
    <visual>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.03" length="0.07"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.03" length="0.07"/></geometry>
    </collision>
  </link>

  <link name="link5">
    <inertial>
      <origin xyz="0 -0.05 0" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.00018375" ixy="0" ixz="0" iyy="0.0001575" iyz="0" izz="0.00018375"/>
    </inertial>
    <!-- wrist link along -y from the wrist housing (y = -0.02) toward joint6 (y = -0.091), up to the flange disc -->
    <visual>
      <origin xyz="0 -0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.03" length="0.06"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 -0.05 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.03" length="0.06"/></geometry>
    </collision>
  </link>

  <link name="link6">
    <inertial>
      <origin xyz="0 0 -0.0055" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="3.16333e-05" ixy="0" ixz="0" iyy="3.16333e-05" iyz="0" izz="6.125e-05"/>
    </inertial>
    <!-- flange disc, ending at the flange plane z = 0 -->
    <visual>
      <origin xyz="0 0 -0.0055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.011"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.0055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.011"/></geometry>
    </collision>
  </link>

  <link name="gripper_base">
    <inertial>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <mass value="0.45"/>
      <inertia ixx="0.0009375" ixy="0" ixz="0" iyy="0.00076875" iyz="0" izz="0.00043875"/>
    </inertial>
    <!-- gripper body from the flange (z = 0) to z = 0.13, just below the fingers (they start at z = 0.1308);
         the fingers slide along y -->
    <visual>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <geometry><box size="0.06 0.09 0.13"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <geometry><box size="0.06 0.09 0.13"/></geometry>
    </collision>
  </link>

  <!-- Fingers, in each finger's own (joint) frame: local x = finger width, local y = along the finger
       (gripper_base z, y in [-0.005, 0.055]), local z = outward (away from the other finger). The box
       occupies local z in [0.004, 0.012]; local z in [0, 0.004] is left for the simulator's tactile pad. -->
  <link name="link7">
    <inertial>
      <origin xyz="0 0.025 0.008" rpy="0 0 0"/>
      <mass value="0.03"/>
      <inertia ixx="9.16e-06" ixy="0" ixz="0" iyy="1.01562e-06" iyz="0" izz="9.85562e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0.025 0.008" rpy="0 0 0"/>
      <geometry><box size="0.0185 0.06 0.008"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0.025 0.008" rpy="0 0 0"/>
      <geometry><box size="0.0185 0.06 0.008"/></geometry>
    </collision>
  </link>

  <link name="link8">
    <inertial>
      <origin xyz="0 0.025 0.008" rpy="0 0 0"/>
      <mass value="0.03"/>
      <inertia ixx="9.16e-06" ixy="0" ixz="0" iyy="1.01562e-06" iyz="0" izz="9.85562e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0.025 0.008" rpy="0 0 0"/>
      <geometry><box size="0.0185 0.06 0.008"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0.025 0.008" rpy="0 0 0"/>
      <geometry><box size="0.0185 0.06 0.008"/></geometry>
    </collision>
  </link>

  <!-- Tool centre point: the grasp centre between the pads, on the flange z axis at z = 0.1708
       (0.035 m beyond the finger joints at z = 0.1358; the fingers span z in [0.1308, 0.1908], so this is
       20 mm short of the finger tips). No mass, no shapes. -->
  <link name="tcp"/>

  <joint name="joint1" type="revolute">
    <origin xyz="0 0 0.123" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.618" upper="2.618" effort="100" velocity="5"/>
  </joint>

  <joint name="joint2" type="revolute">
    <origin xyz="0 0 0" rpy="1.5708 -0.1359 -3.1416"/>
    <parent link="link1"/>
    <child link="link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="3.14" effort="100" velocity="5"/>
  </joint>

  <joint name="joint3" type="revolute">
    <origin xyz="0.28503 0 0" rpy="0 0 -1.7939"/>
    <parent link="link2"/>
    <child link="link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="0" effort="100" velocity="5"/>
  </joint>

  <joint name="joint4" type="revolute">
    <origin xyz="-0.021984 -0.25075 0" rpy="1.5708 0 0"/>
    <parent link="link3"/>
    <child link="link4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.745" upper="1.745" effort="100" velocity="5"/>
  </joint>

  <joint name="joint5" type="revolute">
    <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
    <parent link="link4"/>
    <child link="link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.22" upper="1.22" effort="100" velocity="5"/>
  </joint>

  <joint name="joint6" type="revolute">
    <origin xyz="8.8259e-05 -0.091 0" rpy="1.5708 0 0"/>
    <parent link="link5"/>
    <child link="link6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0944" upper="2.0944" effort="100" velocity="3"/>
  </joint>

  <joint name="joint6_to_gripper_base" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="link6"/>
    <child link="gripper_base"/>
  </joint>

  <!-- joint7 moves link7 toward gripper_base -y as it opens (0 .. 0.035 m, half the total opening) -->
  <joint name="joint7" type="prismatic">
    <origin xyz="0 0 0.1358" rpy="1.5708 0 0"/>
    <parent link="gripper_base"/>
    <child link="link7"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.035" effort="10" velocity="1"/>
  </joint>

  <!-- joint8 moves link8 toward gripper_base +y as it opens (-0.035 .. 0 m) -->
  <joint name="joint8" type="prismatic">
    <origin xyz="0 0 0.1358" rpy="1.5708 0 -3.1416"/>
    <parent link="gripper_base"/>
    <child link="link8"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.035" upper="0" effort="10" velocity="1"/>
  </joint>

  <joint name="joint_tcp" type="fixed">
    <origin xyz="0 0 0.1708" rpy="0 0 0"/>
    <parent link="gripper_base"/>
    <child link="tcp"/>
  </joint>

</robot>
