<?xml version="1.0"?>
<!--
  tx90_polish.urdf - Staubli TX90 with an OptoForce HEX-70 F/T sensor and a ball-ended polishing
  spindle, written for the surftrack project from docs/model.md and /work/shared/reference/tx90.md.
  SI units throughout (m, kg, rad, rad/s, N*m). Base frame {B} = base_link, z up.

  ARM (tx90.md): six revolute joints, every joint origin rpy = 0, zero pose = arm straight up.
    joint origins [m]: j1 (0,0,0.478) z | j2 (0.05,0,0) y | j3 (0,0.05,0.425) y | j4 (0,0,0) z
                       j5 (0,0,0.425) y | j6 (0,0,0.100) z
    limits = tx90.md degrees converted exactly (math.radians); velocity = max joint speed;
    effort = tx90.md torques. Flange = link_6 origin, at (0.05, 0.05, 1.428) m at the zero pose.
    Inertials: the tx90.md table verbatim (CAD-shell derived, approximate).
    Geometry: the arm links carry VISUAL-ONLY primitives (rough envelopes, not the real shells) and
    no collision: only the tool ball is meant to touch the workpiece, and arm/workpiece collisions
    would add contact forces the force sensor model does not see.

  TOOL STACK (fixed joints, all rpy = 0, so every tool frame is parallel to the flange frame;
  z along the flange normal pointing away from the flange):
    flange      at link_6 origin, identity. Placeholder mass 1e-3 kg (the flange plate itself is in
                link_6's inertial) so PyBullet does not give the link its 1 kg default.
    ft_sensor   origin = HEX-70 measuring frame on its TOOL-SIDE face, 0.0315 m from the flange.
                Body: cylinder D 0.070 m x 0.0315 m (OptoForce HEX-70 datasheet size), 0.35 kg,
                modelled as a solid cylinder, CoM at the body centre (z = -0.01575 in this frame).
    tool_clamp  origin = sensor tool-side face (identity w.r.t. ft_sensor). Aluminium clamp plate
                0.080 x 0.080 x 0.0125 m, 0.22 kg (0.080*0.080*0.0125 m^3 * 2700 kg/m^3 = 0.216 kg
                plus screws), solid box, CoM at z = 0.00625.
    spindle     origin = rear face of the spindle on the plate's tool side (z = 0.0125 from
                tool_clamp). Electric spindle body: cylinder D 0.045 m x 0.160 m, 1.0 kg (chosen
                in the 0.8-1.2 kg range of small D 45 mm polishing spindles), solid cylinder, CoM
                at z = 0.080. Visual also shows the collet nut (D 0.020 x 0.010 m) and the D 6 mm
                shank; their mass is inside the 1.0 kg.
    tool_ball   origin = CENTRE of the D 14 mm ball head, 0.186 m from the spindle origin
                (0.160 m body + 0.026 m collet nut + shank stick-out to the ball centre).
                Sphere radius 0.007 m, visual + COLLISION (the only collision shape in the robot).
                Mass 0.012 kg (steel ball D 14 mm = 0.0113 kg), solid-sphere inertia.
    Flange -> ball centre: 0.0315 + 0 + 0.0125 + 0.186 = 0.230 m along flange z.
    Tool stack mass (sensor + clamp + spindle + ball): 1.582 kg.

  PYBULLET: a collision shape on a link joined by a fixed joint produced no contact force with
  pybullet 3.2.7. The simulator loads this file with p.URDF_MERGE_FIXED_LINKS, which merges
  flange..tool_ball (inertia and the ball sphere) into link_6; tests/test_kinematics.py checks that
  the merged ball collides with a nonzero normal force.
-->
<robot name="tx90_polish">
  <material name="staubli_yellow">
    <color rgba="0.95 0.75 0.10 1.0"/>
  </material>
  <material name="dark_grey">
    <color rgba="0.25 0.25 0.25 1.0"/>
  </material>
  <material name="aluminium">
    <color rgba="0.75 0.75 0.78 1.0"/>
  </material>
  <material name="sensor_blue">
    <color rgba="0.15 0.35 0.75 1.0"/>
  </material>
  <material name="ball_white">
    <color rgba="0.95 0.95 0.95 1.0"/>
  </material>

  <!-- ============================== ARM ============================== -->
  <link name="base_link">
    <inertial>
      <origin xyz="0.0143 0 0.1223" rpy="0 0 0"/>
      <mass value="10.733"/>
      <inertia ixx="0.0966" ixy="0" ixz="-0.0038" iyy="0.0876" iyz="0" izz="0.0816"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.11" length="0.30"/>
      </geometry>
      <material name="dark_grey"/>
    </visual>
  </link>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.478" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="6.981317007977318" effort="318"/>
  </joint>

  <link name="link_1">
    <inertial>
      <origin xyz="0.0191 0.0248 -0.0646" rpy="0 0 0"/>
      <mass value="16.935"/>
      <inertia ixx="0.2223" ixy="0.0165" ixz="0.0238" iyy="0.2090" iyz="0.0317" izz="0.1571"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.09" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.10" length="0.18"/>
      </geometry>
      <material name="staubli_yellow"/>
    </visual>
  </link>

  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.050 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.2689280275926285" upper="2.5743606466916362" velocity="6.981317007977318" effort="166"/>
  </joint>

  <link name="link_2">
    <inertial>
      <origin xyz="0 0.2212 0.1731" rpy="0 0 0"/>
      <mass value="12.987"/>
      <inertia ixx="0.4253" ixy="0" ixz="0" iyy="0.4523" iyz="-0.0029" izz="0.0545"/>
    </inertial>
    <!-- shoulder hub (cylinder along y) and upper arm (box along z) -->
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry>
        <cylinder radius="0.08" length="0.16"/>
      </geometry>
      <material name="staubli_yellow"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.2125" rpy="0 0 0"/>
      <geometry>
        <box size="0.10 0.08 0.425"/>
      </geometry>
      <material name="staubli_yellow"/>
    </visual>
  </link>

  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0.050 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.530727415391778" upper="2.530727415391778" velocity="7.504915783575617" effort="76"/>
  </joint>

  <link name="link_3">
    <inertial>
      <origin xyz="0 0.0650 0.0036" rpy="0 0 0"/>
      <mass value="7.502"/>
      <inertia ixx="0.0589" ixy="0" ixz="0" iyy="0.0569" iyz="-0.0037" izz="0.0343"/>
    </inertial>
    <!-- elbow housing, cylinder along y -->
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry>
        <cylinder radius="0.07" length="0.14"/>
      </geometry>
      <material name="staubli_yellow"/>
    </visual>
  </link>

  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.71238898038469" upper="4.71238898038469" velocity="9.42477796076938" effort="34"/>
  </joint>

  <link name="link_4">
    <inertial>
      <origin xyz="-0.0025 0.0500 0.2962" rpy="0 0 0"/>
      <mass value="4.540"/>
      <inertia ixx="0.0432" ixy="0" ixz="-0.0007" iyy="0.0384" iyz="0" izz="0.0145"/>
    </inertial>
    <!-- forearm, cylinder along z -->
    <visual>
      <origin xyz="0 0 0.21" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.05" length="0.36"/>
      </geometry>
      <material name="staubli_yellow"/>
    </visual>
  </link>

  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0 0 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.007128639793479" upper="2.443460952792061" velocity="8.290313946973065" effort="29"/>
  </joint>

  <link name="link_5">
    <inertial>
      <origin xyz="0 0.0499 0.2228" rpy="0 0 0"/>
      <mass value="0.569"/>
      <inertia ixx="0.0011" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="0.0004"/>
    </inertial>
    <!-- wrist housing, cylinder along y -->
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry>
        <cylinder radius="0.045" length="0.10"/>
      </geometry>
      <material name="staubli_yellow"/>
    </visual>
  </link>

  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 0 0.100" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.71238898038469" upper="4.71238898038469" velocity="13.264502315156905" effort="11"/>
  </joint>

  <link name="link_6">
    <inertial>
      <origin xyz="-0.0002 0.0500 -0.0063" rpy="0 0 0"/>
      <mass value="0.031"/>
      <inertia ixx="1.2e-5" ixy="0" ixz="0" iyy="1.1e-5" iyz="0" izz="2.2e-5"/>
    </inertial>
    <!-- tool flange disc D 63 mm, its face at the link_6 origin -->
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.0315" length="0.02"/>
      </geometry>
      <material name="dark_grey"/>
    </visual>
  </link>

  <!-- ============================ TOOL STACK ============================ -->
  <joint name="flange_joint" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <link name="flange">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/>
    </inertial>
  </link>

  <joint name="ft_sensor_joint" type="fixed">
    <parent link="flange"/>
    <child link="ft_sensor"/>
    <origin xyz="0 0 0.0315" rpy="0 0 0"/>
  </joint>

  <!-- OptoForce HEX-70; origin = measuring frame on the tool-side face -->
  <link name="ft_sensor">
    <inertial>
      <origin xyz="0 0 -0.01575" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="1.3613e-4" ixy="0" ixz="0" iyy="1.3613e-4" iyz="0" izz="2.14375e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.01575" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.035" length="0.0315"/>
      </geometry>
      <material name="sensor_blue"/>
    </visual>
  </link>

  <joint name="tool_clamp_joint" type="fixed">
    <parent link="ft_sensor"/>
    <child link="tool_clamp"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <link name="tool_clamp">
    <inertial>
      <origin xyz="0 0 0.00625" rpy="0 0 0"/>
      <mass value="0.22"/>
      <inertia ixx="1.2020e-4" ixy="0" ixz="0" iyy="1.2020e-4" iyz="0" izz="2.3467e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.00625" rpy="0 0 0"/>
      <geometry>
        <box size="0.08 0.08 0.0125"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
  </link>

  <joint name="spindle_joint" type="fixed">
    <parent link="tool_clamp"/>
    <child link="spindle"/>
    <origin xyz="0 0 0.0125" rpy="0 0 0"/>
  </joint>

  <link name="spindle">
    <inertial>
      <origin xyz="0 0 0.080" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="2.2599e-3" ixy="0" ixz="0" iyy="2.2599e-3" iyz="0" izz="2.53125e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.080" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.0225" length="0.160"/>
      </geometry>
      <material name="dark_grey"/>
    </visual>
    <!-- collet nut -->
    <visual>
      <origin xyz="0 0 0.165" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.010" length="0.010"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
    <!-- D 6 mm shank from the collet nut to the ball centre -->
    <visual>
      <origin xyz="0 0 0.178" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.003" length="0.016"/>
      </geometry>
      <material name="aluminium"/>
    </visual>
  </link>

  <joint name="tool_ball_joint" type="fixed">
    <parent link="spindle"/>
    <child link="tool_ball"/>
    <origin xyz="0 0 0.186" rpy="0 0 0"/>
  </joint>

  <!-- D 14 mm polishing ball; origin = ball centre; the only collision shape of the robot -->
  <link name="tool_ball">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.012"/>
      <inertia ixx="2.352e-7" ixy="0" ixz="0" iyy="2.352e-7" iyz="0" izz="2.352e-7"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.007"/>
      </geometry>
      <material name="ball_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.007"/>
      </geometry>
    </collision>
  </link>
</robot>
