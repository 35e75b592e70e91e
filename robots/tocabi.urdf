<?xml version="1.0"?>
<!-- TOCABI humanoid upper body (SNU DYROS, TOCABI v2), kinematics only, written for tinode
     from the published joint origins, axes and limits. Base Pelvis_Link; legs, neck and
     head are left out. The wrist roll origins keep the published 3.1415 (not pi). -->
<robot name="tocabi">
  <link name="Pelvis_Link"/>
  <link name="Waist1_Link"/>
  <joint name="Waist1_Joint" type="revolute">
    <parent link="Pelvis_Link"/>
    <child link="Waist1_Link"/>
    <origin xyz="0.11 0 0.1979" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094" upper="2.094" effort="500" velocity="100"/>
  </joint>
  <link name="Waist2_Link"/>
  <joint name="Waist2_Joint" type="revolute">
    <parent link="Waist1_Link"/>
    <child link="Waist2_Link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094" upper="2.094" effort="500" velocity="100"/>
  </joint>
  <link name="Upperbody_Link"/>
  <joint name="Upperbody_Joint" type="revolute">
    <parent link="Waist2_Link"/>
    <child link="Upperbody_Link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-2.094" upper="2.094" effort="500" velocity="100"/>
  </joint>
  <link name="L_Shoulder1_Link"/>
  <joint name="L_Shoulder1_Joint" type="revolute">
    <parent link="Upperbody_Link"/>
    <child link="L_Shoulder1_Link"/>
    <origin xyz="0.023 0.154 0.2275" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.09" upper="1.54" effort="500" velocity="100"/>
  </joint>
  <link name="L_Shoulder2_Link"/>
  <joint name="L_Shoulder2_Joint" type="revolute">
    <parent link="L_Shoulder1_Link"/>
    <child link="L_Shoulder2_Link"/>
    <origin xyz="0 0.0341 0.065" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="100"/>
  </joint>
  <link name="L_Shoulder3_Link"/>
  <joint name="L_Shoulder3_Joint" type="revolute">
    <parent link="L_Shoulder2_Link"/>
    <child link="L_Shoulder3_Link"/>
    <origin xyz="0 0.115 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-1.9199" upper="1.9199" effort="500" velocity="100"/>
  </joint>
  <link name="L_Armlink_Link"/>
  <joint name="L_Armlink_Joint" type="revolute">
    <parent link="L_Shoulder3_Link"/>
    <child link="L_Armlink_Link"/>
    <origin xyz="0 0.1281 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="100"/>
  </joint>
  <link name="L_Elbow_Link"/>
  <joint name="L_Elbow_Joint" type="revolute">
    <parent link="L_Armlink_Link"/>
    <child link="L_Elbow_Link"/>
    <origin xyz="0 0.207 -0.0325" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14159" upper="2.8" effort="500" velocity="100"/>
  </joint>
  <link name="L_Forearm_Link"/>
  <joint name="L_Forearm_Joint" type="revolute">
    <parent link="L_Elbow_Link"/>
    <child link="L_Forearm_Link"/>
    <origin xyz="0 0.1244 0.0325" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="100"/>
  </joint>
  <link name="L_Wrist1_Link"/>
  <joint name="L_Wrist1_Joint" type="revolute">
    <parent link="L_Forearm_Link"/>
    <child link="L_Wrist1_Link"/>
    <origin xyz="0 0.1451 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="100"/>
  </joint>
  <link name="L_Wrist2_Link"/>
  <joint name="L_Wrist2_Joint" type="revolute">
    <parent link="L_Wrist1_Link"/>
    <child link="L_Wrist2_Link"/>
    <origin xyz="0 0.046 0" rpy="1.5708 3.1415 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094" upper="2.094" effort="500" velocity="100"/>
  </joint>
  <link name="R_Shoulder1_Link"/>
  <joint name="R_Shoulder1_Joint" type="revolute">
    <parent link="Upperbody_Link"/>
    <child link="R_Shoulder1_Link"/>
    <origin xyz="0.023 -0.154 0.2275" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.54" upper="2.09" effort="500" velocity="100"/>
  </joint>
  <link name="R_Shoulder2_Link"/>
  <joint name="R_Shoulder2_Joint" type="revolute">
    <parent link="R_Shoulder1_Link"/>
    <child link="R_Shoulder2_Link"/>
    <origin xyz="0 -0.0341 0.065" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="100"/>
  </joint>
  <link name="R_Shoulder3_Link"/>
  <joint name="R_Shoulder3_Joint" type="revolute">
    <parent link="R_Shoulder2_Link"/>
    <child link="R_Shoulder3_Link"/>
    <origin xyz="0 -0.115 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-1.9199" upper="1.9199" effort="500" velocity="100"/>
  </joint>
  <link name="R_Armlink_Link"/>
  <joint name="R_Armlink_Joint" type="revolute">
    <parent link="R_Shoulder3_Link"/>
    <child link="R_Armlink_Link"/>
    <origin xyz="0 -0.1281 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="100"/>
  </joint>
  <link name="R_Elbow_Link"/>
  <joint name="R_Elbow_Joint" type="revolute">
    <parent link="R_Armlink_Link"/>
    <child link="R_Elbow_Link"/>
    <origin xyz="0 -0.207 -0.0325" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.967" upper="3.14159" effort="500" velocity="100"/>
  </joint>
  <link name="R_Forearm_Link"/>
  <joint name="R_Forearm_Joint" type="revolute">
    <parent link="R_Elbow_Link"/>
    <child link="R_Forearm_Link"/>
    <origin xyz="0 -0.1244 0.0325" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="100"/>
  </joint>
  <link name="R_Wrist1_Link"/>
  <joint name="R_Wrist1_Joint" type="revolute">
    <parent link="R_Forearm_Link"/>
    <child link="R_Wrist1_Link"/>
    <origin xyz="0 -0.1451 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="100"/>
  </joint>
  <link name="R_Wrist2_Link"/>
  <joint name="R_Wrist2_Joint" type="revolute">
    <parent link="R_Wrist1_Link"/>
    <child link="R_Wrist2_Link"/>
    <origin xyz="0 -0.046 0" rpy="-1.5708 3.1415 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.094" upper="2.094" effort="500" velocity="100"/>
  </joint>
</robot>
