<!--
  A1-class quadruped written for agile_nav from the public Unitree A1 figures:
  trunk 0.267 x 0.194 x 0.114 m, hips at (+-0.1805, +-0.047, 0), thigh joint 0.0838 m further out,
  thigh and calf 0.2 m, foot sphere r 0.02 m; masses trunk 6.0, hip 0.595, thigh 0.888, calf 0.151,
  foot 0.06 kg (12.776 kg in all). Joint limits hip +-46 deg, thigh -60..240 deg, calf -154.5..-52.5 deg.

  Kept deliberately plain so Pinocchio's MJCF parser reads it too: radians, explicit <inertial> on every
  body, no default classes, no meshes, no actuators (the simulator's scene adds one PD + feed-forward
  motor per joint, agile_nav/sim/scene.py, so this file stays what Pinocchio reads).
  Geom group 1 = robot (the lidar ignores it), group 0 = world. Robot geoms have conaffinity 0, so the
  robot never collides with itself but does collide with the world (contype 1, conaffinity 1).
-->
<mujoco model="a1">
  <compiler angle="radian" autolimits="true"/>

  <worldbody>
    <body name="trunk" pos="0 0 0.30">
      <freejoint name="floating_base"/>
      <inertial pos="0 0 0" mass="6.0" diaginertia="0.025316 0.042143 0.054462"/>
      <geom name="trunk" type="box" size="0.1335 0.097 0.057" group="1" contype="1" conaffinity="0"
            rgba="0.25 0.25 0.3 1"/>
      <geom name="lidar_mount" type="cylinder" size="0.033 0.03" pos="0.12 0 0.087" group="1" contype="1"
            conaffinity="0" rgba="0.1 0.1 0.1 1"/>
      <site name="imu_link" pos="0 0 0" size="0.01"/>
      <site name="lidar_link" pos="0.12 0 0.117" size="0.01"/>

      <!-- front left -->
      <body name="FL_hip" pos="0.1805 0.047 0">
        <inertial pos="-0.003311 0.000635 0.000031" mass="0.595" diaginertia="0.000401 0.000690 0.000473"/>
        <joint name="FL_hip_joint" axis="1 0 0" range="-0.802851 0.802851" armature="0.01" damping="0.01"/>
        <geom name="FL_hip" type="cylinder" size="0.046 0.02" pos="0 0.03 0" euler="1.5708 0 0" group="1"
              contype="1" conaffinity="0" rgba="0.6 0.6 0.6 1"/>
        <body name="FL_thigh" pos="0 0.0838 0">
          <inertial pos="-0.003237 -0.022327 -0.027326" mass="0.888"
                    diaginertia="0.004847 0.004505 0.001199"/>
          <joint name="FL_thigh_joint" axis="0 1 0" range="-1.047198 4.188790" armature="0.01" damping="0.01"/>
          <geom name="FL_thigh" type="box" size="0.0123 0.01225 0.1" pos="0 0 -0.1"
                group="1" contype="1" conaffinity="0" rgba="0.8 0.8 0.8 1"/>
          <body name="FL_calf" pos="0 0 -0.2">
            <inertial pos="0.006435 0 -0.107388" mass="0.151" diaginertia="0.002727 0.002742 0.0000295"/>
            <joint name="FL_calf_joint" axis="0 1 0" range="-2.696534 -0.916298" armature="0.01" damping="0.01"/>
            <geom name="FL_calf" type="capsule" size="0.011" fromto="0 0 -0.02 0 0 -0.17" group="1"
                  contype="1" conaffinity="0" rgba="0.5 0.5 0.5 1"/>
            <body name="FL_foot" pos="0 0 -0.2">
              <inertial pos="0 0 0" mass="0.06" diaginertia="0.0000096 0.0000096 0.0000096"/>
              <geom name="FL_foot" type="sphere" size="0.02" group="1" contype="1" conaffinity="0"
                    friction="0.8 0.02 0.01" rgba="0.1 0.1 0.1 1"/>
              <site name="FL_foot_site" pos="0 0 0" size="0.005"/>
            </body>
          </body>
        </body>
      </body>

      <!-- front right -->
      <body name="FR_hip" pos="0.1805 -0.047 0">
        <inertial pos="-0.003311 -0.000635 0.000031" mass="0.595" diaginertia="0.000401 0.000690 0.000473"/>
        <joint name="FR_hip_joint" axis="1 0 0" range="-0.802851 0.802851" armature="0.01" damping="0.01"/>
        <geom name="FR_hip" type="cylinder" size="0.046 0.02" pos="0 -0.03 0" euler="1.5708 0 0" group="1"
              contype="1" conaffinity="0" rgba="0.6 0.6 0.6 1"/>
        <body name="FR_thigh" pos="0 -0.0838 0">
          <inertial pos="-0.003237 0.022327 -0.027326" mass="0.888"
                    diaginertia="0.004847 0.004505 0.001199"/>
          <joint name="FR_thigh_joint" axis="0 1 0" range="-1.047198 4.188790" armature="0.01" damping="0.01"/>
          <geom name="FR_thigh" type="box" size="0.0123 0.01225 0.1" pos="0 0 -0.1"
                group="1" contype="1" conaffinity="0" rgba="0.8 0.8 0.8 1"/>
          <body name="FR_calf" pos="0 0 -0.2">
            <inertial pos="0.006435 0 -0.107388" mass="0.151" diaginertia="0.002727 0.002742 0.0000295"/>
            <joint name="FR_calf_joint" axis="0 1 0" range="-2.696534 -0.916298" armature="0.01" damping="0.01"/>
            <geom name="FR_calf" type="capsule" size="0.011" fromto="0 0 -0.02 0 0 -0.17" group="1"
                  contype="1" conaffinity="0" rgba="0.5 0.5 0.5 1"/>
            <body name="FR_foot" pos="0 0 -0.2">
              <inertial pos="0 0 0" mass="0.06" diaginertia="0.0000096 0.0000096 0.0000096"/>
              <geom name="FR_foot" type="sphere" size="0.02" group="1" contype="1" conaffinity="0"
                    friction="0.8 0.02 0.01" rgba="0.1 0.1 0.1 1"/>
              <site name="FR_foot_site" pos="0 0 0" size="0.005"/>
            </body>
          </body>
        </body>
      </body>

      <!-- rear left -->
      <body name="RL_hip" pos="-0.1805 0.047 0">
        <inertial pos="0.003311 0.000635 0.000031" mass="0.595" diaginertia="0.000401 0.000690 0.000473"/>
        <joint name="RL_hip_joint" axis="1 0 0" range="-0.802851 0.802851" armature="0.01" damping="0.01"/>
        <geom name="RL_hip" type="cylinder" size="0.046 0.02" pos="0 0.03 0" euler="1.5708 0 0" group="1"
              contype="1" conaffinity="0" rgba="0.6 0.6 0.6 1"/>
        <body name="RL_thigh" pos="0 0.0838 0">
          <inertial pos="-0.003237 -0.022327 -0.027326" mass="0.888"
                    diaginertia="0.004847 0.004505 0.001199"/>
          <joint name="RL_thigh_joint" axis="0 1 0" range="-1.047198 4.188790" armature="0.01" damping="0.01"/>
          <geom name="RL_thigh" type="box" size="0.0123 0.01225 0.1" pos="0 0 -0.1"
                group="1" contype="1" conaffinity="0" rgba="0.8 0.8 0.8 1"/>
          <body name="RL_calf" pos="0 0 -0.2">
            <inertial pos="0.006435 0 -0.107388" mass="0.151" diaginertia="0.002727 0.002742 0.0000295"/>
            <joint name="RL_calf_joint" axis="0 1 0" range="-2.696534 -0.916298" armature="0.01" damping="0.01"/>
            <geom name="RL_calf" type="capsule" size="0.011" fromto="0 0 -0.02 0 0 -0.17" group="1"
                  contype="1" conaffinity="0" rgba="0.5 0.5 0.5 1"/>
            <body name="RL_foot" pos="0 0 -0.2">
              <inertial pos="0 0 0" mass="0.06" diaginertia="0.0000096 0.0000096 0.0000096"/>
              <geom name="RL_foot" type="sphere" size="0.02" group="1" contype="1" conaffinity="0"
                    friction="0.8 0.02 0.01" rgba="0.1 0.1 0.1 1"/>
              <site name="RL_foot_site" pos="0 0 0" size="0.005"/>
            </body>
          </body>
        </body>
      </body>

      <!-- rear right -->
      <body name="RR_hip" pos="-0.1805 -0.047 0">
        <inertial pos="0.003311 -0.000635 0.000031" mass="0.595" diaginertia="0.000401 0.000690 0.000473"/>
        <joint name="RR_hip_joint" axis="1 0 0" range="-0.802851 0.802851" armature="0.01" damping="0.01"/>
        <geom name="RR_hip" type="cylinder" size="0.046 0.02" pos="0 -0.03 0" euler="1.5708 0 0" group="1"
              contype="1" conaffinity="0" rgba="0.6 0.6 0.6 1"/>
        <body name="RR_thigh" pos="0 -0.0838 0">
          <inertial pos="-0.003237 0.022327 -0.027326" mass="0.888"
                    diaginertia="0.004847 0.004505 0.001199"/>
          <joint name="RR_thigh_joint" axis="0 1 0" range="-1.047198 4.188790" armature="0.01" damping="0.01"/>
          <geom name="RR_thigh" type="box" size="0.0123 0.01225 0.1" pos="0 0 -0.1"
                group="1" contype="1" conaffinity="0" rgba="0.8 0.8 0.8 1"/>
          <body name="RR_calf" pos="0 0 -0.2">
            <inertial pos="0.006435 0 -0.107388" mass="0.151" diaginertia="0.002727 0.002742 0.0000295"/>
            <joint name="RR_calf_joint" axis="0 1 0" range="-2.696534 -0.916298" armature="0.01" damping="0.01"/>
            <geom name="RR_calf" type="capsule" size="0.011" fromto="0 0 -0.02 0 0 -0.17" group="1"
                  contype="1" conaffinity="0" rgba="0.5 0.5 0.5 1"/>
            <body name="RR_foot" pos="0 0 -0.2">
              <inertial pos="0 0 0" mass="0.06" diaginertia="0.0000096 0.0000096 0.0000096"/>
              <geom name="RR_foot" type="sphere" size="0.02" group="1" contype="1" conaffinity="0"
                    friction="0.8 0.02 0.01" rgba="0.1 0.1 0.1 1"/>
              <site name="RR_foot_site" pos="0 0 0" size="0.005"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
