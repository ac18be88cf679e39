<!--
  MuGen's own Unitree G1 23-DoF model (mugen_gym/assets/g1_23dof.xml).

  Kinematic offsets, inertials, joint ranges and effort limits are facts taken from
  Unitree's official g1_23dof description (BSD-3-Clause, Copyright Unitree Robotics);
  collision and visual geometry are our own primitives (no meshes), the actuators are
  position servos with gains from the motors' armature (kp = J w^2, kd = 2 zeta J w,
  w = 2 pi 10 Hz, zeta = 2), and the timestep gives 6 substeps per 30 Hz control step
  (MuGen paper, Tab. hyper).
-->
<mujoco model="mugen_g1_23dof">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0055555556" integrator="implicitfast" cone="pyramidal"/>
  <size memory="2M"/>

  <default>
    <geom contype="1" conaffinity="0" condim="3" friction="1 0.005 0.0001" rgba="0.7 0.7 0.7 1"/>
    <position forcelimited="false"/>
    <default class="m5020">
      <joint armature="0.00361"/>
      <position kp="14.25" kv="0.907"/>
    </default>
    <default class="m7520_14">
      <joint armature="0.010178"/>
      <position kp="40.18" kv="2.558"/>
    </default>
    <default class="m7520_22">
      <joint armature="0.025102"/>
      <position kp="99.1" kv="6.309"/>
    </default>
    <default class="ankle">
      <joint armature="0.007219"/>
      <position kp="28.5" kv="1.814"/>
    </default>
    <default class="leg">
      <!-- legs also collide with each other (bit 2), so feet and shins cannot pass through -->
      <geom contype="3" conaffinity="2"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" density="0" group="1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.3 0.35" rgb2="0.35 0.4 0.45" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
    <texture type="skybox" builtin="gradient" rgb1="0.6 0.7 0.8" rgb2="0.1 0.1 0.15" width="256" height="256"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="1"/>
    <body name="pelvis" pos="0 0 0.793">
      <inertial pos="0 0 -0.07605" quat="1 0 -0.000399148 0" mass="3.813" diaginertia="0.010549 0.0093089 0.0079184"/>
      <freejoint name="floating_base_joint"/>
      <geom type="capsule" fromto="0 -0.055 -0.08 0 0.055 -0.08" size="0.065" rgba="0.2 0.2 0.2 1"/>
      <site name="imu_in_pelvis" pos="0.04525 0 -0.08339" size="0.01"/>
      <body name="left_hip_pitch_link" pos="0 0.064452 -0.1027">
        <inertial pos="0.002741 0.047791 -0.02606" quat="0.954862 0.293964 0.0302556 0.030122" mass="1.35" diaginertia="0.00181517 0.00153422 0.00116212"/>
        <joint name="left_hip_pitch_joint" class="m7520_14" axis="0 1 0" range="-2.5307 2.8798" actuatorfrcrange="-88 88"/>
        <geom type="sphere" pos="0 0.05 -0.02" size="0.04" class="visual"/>
        <body name="left_hip_roll_link" pos="0 0.052 -0.030465" quat="0.996179 0 -0.0873386 0">
          <inertial pos="0.029812 -0.001045 -0.087934" quat="0.977808 -1.97119e-05 0.205576 -0.0403793" mass="1.52" diaginertia="0.00254986 0.00241169 0.00148755"/>
          <joint name="left_hip_roll_joint" class="m7520_22" axis="1 0 0" range="-0.5236 2.9671" actuatorfrcrange="-88 88"/>
          <geom type="capsule" fromto="0.03 0 0 0.03 0 -0.09" size="0.045" class="visual"/>
          <body name="left_hip_yaw_link" pos="0.025001 0 -0.12412">
            <inertial pos="-0.057709 -0.010981 -0.15078" quat="0.600598 0.15832 0.223482 0.751181" mass="1.702" diaginertia="0.00776166 0.00717575 0.00160139"/>
            <joint name="left_hip_yaw_joint" class="m7520_14" axis="0 0 1" range="-2.7576 2.7576" actuatorfrcrange="-88 88"/>
            <geom type="capsule" fromto="-0.01 0 -0.04 -0.07 0 -0.17" size="0.055"/>
            <body name="left_knee_link" pos="-0.078273 0.0021489 -0.17734" quat="0.996179 0 0.0873386 0">
              <inertial pos="0.005457 0.003964 -0.12074" quat="0.923418 -0.0327699 0.0158246 0.382067" mass="1.932" diaginertia="0.0113804 0.0112778 0.00146458"/>
              <joint name="left_knee_joint" class="m7520_22" axis="0 1 0" range="-0.087267 2.8798" actuatorfrcrange="-139 139"/>
              <geom type="capsule" fromto="0.01 0 -0.03 0 0 -0.27" size="0.04" class="leg"/>
              <body name="left_ankle_pitch_link" pos="0 -9.4445e-05 -0.30001">
                <inertial pos="-0.007269 0 0.011137" quat="0.603053 0.369225 0.369225 0.603053" mass="0.074" diaginertia="1.89e-05 1.40805e-05 6.9195e-06"/>
                <joint name="left_ankle_pitch_joint" class="ankle" axis="0 1 0" range="-0.87267 0.5236" actuatorfrcrange="-50 50"/>
                <geom type="sphere" size="0.015" class="visual"/>
                <body name="left_ankle_roll_link" pos="0 0 -0.017558">
                  <inertial pos="0.026505 0 -0.016425" quat="-0.000481092 0.728482 -0.000618967 0.685065" mass="0.608" diaginertia="0.00167218 0.0016161 0.000217621"/>
                  <joint name="left_ankle_roll_joint" class="ankle" axis="1 0 0" range="-0.2618 0.2618" actuatorfrcrange="-50 50"/>
                  <geom name="left_foot_0" type="capsule" fromto="-0.05 0.025 -0.025 0.12 0.025 -0.025" size="0.01" class="leg" rgba="0.2 0.2 0.2 1"/>
                  <geom name="left_foot_1" type="capsule" fromto="-0.05 -0.025 -0.025 0.12 -0.025 -0.025" size="0.01" class="leg" rgba="0.2 0.2 0.2 1"/>
                  <geom type="box" pos="0.035 0 -0.005" size="0.1 0.035 0.015" class="visual" rgba="0.2 0.2 0.2 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="right_hip_pitch_link" pos="0 -0.064452 -0.1027">
        <inertial pos="0.002741 -0.047791 -0.02606" quat="0.954862 -0.293964 0.0302556 -0.030122" mass="1.35" diaginertia="0.00181517 0.00153422 0.00116212"/>
        <joint name="right_hip_pitch_joint" class="m7520_14" axis="0 1 0" range="-2.5307 2.8798" actuatorfrcrange="-88 88"/>
        <geom type="sphere" pos="0 -0.05 -0.02" size="0.04" class="visual"/>
        <body name="right_hip_roll_link" pos="0 -0.052 -0.030465" quat="0.996179 0 -0.0873386 0">
          <inertial pos="0.029812 0.001045 -0.087934" quat="0.977808 1.97119e-05 0.205576 0.0403793" mass="1.52" diaginertia="0.00254986 0.00241169 0.00148755"/>
          <joint name="right_hip_roll_joint" class="m7520_22" axis="1 0 0" range="-2.9671 0.5236" actuatorfrcrange="-88 88"/>
          <geom type="capsule" fromto="0.03 0 0 0.03 0 -0.09" size="0.045" class="visual"/>
          <body name="right_hip_yaw_link" pos="0.025001 0 -0.12412">
            <inertial pos="-0.057709 0.010981 -0.15078" quat="0.751181 0.223482 0.15832 0.600598" mass="1.702" diaginertia="0.00776166 0.00717575 0.00160139"/>
            <joint name="right_hip_yaw_joint" class="m7520_14" axis="0 0 1" range="-2.7576 2.7576" actuatorfrcrange="-88 88"/>
            <geom type="capsule" fromto="-0.01 0 -0.04 -0.07 0 -0.17" size="0.055"/>
            <body name="right_knee_link" pos="-0.078273 -0.0021489 -0.17734" quat="0.996179 0 0.0873386 0">
              <inertial pos="0.005457 -0.003964 -0.12074" quat="0.923439 0.0345276 0.0116333 -0.382012" mass="1.932" diaginertia="0.011374 0.0112843 0.00146452"/>
              <joint name="right_knee_joint" class="m7520_22" axis="0 1 0" range="-0.087267 2.8798" actuatorfrcrange="-139 139"/>
              <geom type="capsule" fromto="0.01 0 -0.03 0 0 -0.27" size="0.04" class="leg"/>
              <body name="right_ankle_pitch_link" pos="0 9.4445e-05 -0.30001">
                <inertial pos="-0.007269 0 0.011137" quat="0.603053 0.369225 0.369225 0.603053" mass="0.074" diaginertia="1.89e-05 1.40805e-05 6.9195e-06"/>
                <joint name="right_ankle_pitch_joint" class="ankle" axis="0 1 0" range="-0.87267 0.5236" actuatorfrcrange="-50 50"/>
                <geom type="sphere" size="0.015" class="visual"/>
                <body name="right_ankle_roll_link" pos="0 0 -0.017558">
                  <inertial pos="0.026505 0 -0.016425" quat="0.000481092 0.728482 0.000618967 0.685065" mass="0.608" diaginertia="0.00167218 0.0016161 0.000217621"/>
                  <joint name="right_ankle_roll_joint" class="ankle" axis="1 0 0" range="-0.2618 0.2618" actuatorfrcrange="-50 50"/>
                  <geom name="right_foot_0" type="capsule" fromto="-0.05 0.025 -0.025 0.12 0.025 -0.025" size="0.01" class="leg" rgba="0.2 0.2 0.2 1"/>
                  <geom name="right_foot_1" type="capsule" fromto="-0.05 -0.025 -0.025 0.12 -0.025 -0.025" size="0.01" class="leg" rgba="0.2 0.2 0.2 1"/>
                  <geom type="box" pos="0.035 0 -0.005" size="0.1 0.035 0.015" class="visual" rgba="0.2 0.2 0.2 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="torso_link" pos="-0.0039635 0 0.054">
        <inertial pos="0.0034309 0.00025505 0.174524" quat="0.99988 0.000261157 0.0149809 -0.0038211" mass="9.842" diaginertia="0.135151 0.123088 0.0327256"/>
        <joint name="waist_yaw_joint" class="m7520_14" axis="0 0 1" range="-2.618 2.618" actuatorfrcrange="-88 88"/>
        <geom type="capsule" fromto="0.005 0 0.06 0.005 0 0.3" size="0.09"/>
        <geom type="sphere" pos="0.01 0 0.42" size="0.065"/>
        <site name="imu_in_torso" pos="-0.03959 -0.00224 0.13792" size="0.01"/>
        <body name="left_shoulder_pitch_link" pos="0.0039563 0.10022 0.23778" quat="0.990264 0.139201 1.38722e-05 -9.86868e-05">
          <inertial pos="0 0.035892 -0.011628" quat="0.654152 0.0130458 -0.326267 0.68225" mass="0.718" diaginertia="0.000465864 0.000432842 0.000406394"/>
          <joint name="left_shoulder_pitch_joint" class="m5020" axis="0 1 0" range="-3.0892 2.6704" actuatorfrcrange="-25 25"/>
          <geom type="sphere" pos="0 0.04 -0.01" size="0.035" class="visual"/>
          <body name="left_shoulder_roll_link" pos="0 0.038 -0.013831" quat="0.990268 -0.139172 0 0">
            <inertial pos="-0.000227 0.00727 -0.063243" quat="0.701256 -0.0196223 -0.00710317 0.712604" mass="0.643" diaginertia="0.000691311 0.000618011 0.000388977"/>
            <joint name="left_shoulder_roll_joint" class="m5020" axis="1 0 0" range="-1.5882 2.2515" actuatorfrcrange="-25 25"/>
            <geom type="capsule" fromto="0 0.005 -0.01 0 0.005 -0.09" size="0.035" class="visual"/>
            <body name="left_shoulder_yaw_link" pos="0 0.00624 -0.1032">
              <inertial pos="0.010773 -0.002949 -0.072009" quat="0.716879 -0.0964829 -0.0679942 0.687134" mass="0.734" diaginertia="0.00106187 0.00103217 0.000400661"/>
              <joint name="left_shoulder_yaw_joint" class="m5020" axis="0 0 1" range="-2.618 2.618" actuatorfrcrange="-25 25"/>
              <geom type="capsule" fromto="0.005 0 0 0.015 0 -0.08" size="0.035"/>
              <body name="left_elbow_link" pos="0.015783 0 -0.080518">
                <inertial pos="0.064956 0.004454 -0.010062" quat="0.541765 0.636132 0.388821 0.388129" mass="0.6" diaginertia="0.000443035 0.000421612 0.000259353"/>
                <joint name="left_elbow_joint" class="m5020" axis="0 1 0" range="-1.0472 2.0944" actuatorfrcrange="-25 25"/>
                <geom type="capsule" fromto="0 0 0 0.1 0 -0.01" size="0.03"/>
                <body name="left_wrist_roll_rubber_hand" pos="0.1 0.00188791 -0.01">
                  <inertial pos="0.107947 0.00163512 0.00202245" quat="0.494051 0.504265 0.48416 0.516933" mass="0.356929" diaginertia="0.00200292 0.0019426 0.000195232"/>
                  <joint name="left_wrist_roll_joint" class="m5020" axis="1 0 0" range="-1.97222 1.97222" actuatorfrcrange="-25 25"/>
                  <geom type="capsule" fromto="0.02 0 0 0.2 0 0.01" size="0.035"/>
                </body>
              </body>
            </body>
          </body>
        </body>
        <body name="right_shoulder_pitch_link" pos="0.0039563 -0.10021 0.23778" quat="0.990264 -0.139201 1.38722e-05 9.86868e-05">
          <inertial pos="0 -0.035892 -0.011628" quat="0.68225 -0.326267 0.0130458 0.654152" mass="0.718" diaginertia="0.000465864 0.000432842 0.000406394"/>
          <joint name="right_shoulder_pitch_joint" class="m5020" axis="0 1 0" range="-3.0892 2.6704" actuatorfrcrange="-25 25"/>
          <geom type="sphere" pos="0 -0.04 -0.01" size="0.035" class="visual"/>
          <body name="right_shoulder_roll_link" pos="0 -0.038 -0.013831" quat="0.990268 0.139172 0 0">
            <inertial pos="-0.000227 -0.00727 -0.063243" quat="0.712604 -0.00710317 -0.0196223 0.701256" mass="0.643" diaginertia="0.000691311 0.000618011 0.000388977"/>
            <joint name="right_shoulder_roll_joint" class="m5020" axis="1 0 0" range="-2.2515 1.5882" actuatorfrcrange="-25 25"/>
            <geom type="capsule" fromto="0 -0.005 -0.01 0 -0.005 -0.09" size="0.035" class="visual"/>
            <body name="right_shoulder_yaw_link" pos="0 -0.00624 -0.1032">
              <inertial pos="0.010773 0.002949 -0.072009" quat="0.687134 -0.0679942 -0.0964829 0.716879" mass="0.734" diaginertia="0.00106187 0.00103217 0.000400661"/>
              <joint name="right_shoulder_yaw_joint" class="m5020" axis="0 0 1" range="-2.618 2.618" actuatorfrcrange="-25 25"/>
              <geom type="capsule" fromto="0.005 0 0 0.015 0 -0.08" size="0.035"/>
              <body name="right_elbow_link" pos="0.015783 0 -0.080518">
                <inertial pos="0.064956 -0.004454 -0.010062" quat="0.388129 0.388821 0.636132 0.541765" mass="0.6" diaginertia="0.000443035 0.000421612 0.000259353"/>
                <joint name="right_elbow_joint" class="m5020" axis="0 1 0" range="-1.0472 2.0944" actuatorfrcrange="-25 25"/>
                <geom type="capsule" fromto="0 0 0 0.1 0 -0.01" size="0.03"/>
                <body name="right_wrist_roll_rubber_hand" pos="0.1 -0.00188791 -0.01">
                  <inertial pos="0.107947 -0.00163512 0.00202245" quat="0.516933 0.48416 0.504265 0.494051" mass="0.356929" diaginertia="0.00200292 0.0019426 0.000195232"/>
                  <joint name="right_wrist_roll_joint" class="m5020" axis="1 0 0" range="-1.97222 1.97222" actuatorfrcrange="-25 25"/>
                  <geom type="capsule" fromto="0.02 0 0 0.2 0 0.01" size="0.035"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="left_hip_pitch_joint" joint="left_hip_pitch_joint" class="m7520_14" inheritrange="0"/>
    <position name="left_hip_roll_joint" joint="left_hip_roll_joint" class="m7520_22" inheritrange="0"/>
    <position name="left_hip_yaw_joint" joint="left_hip_yaw_joint" class="m7520_14" inheritrange="0"/>
    <position name="left_knee_joint" joint="left_knee_joint" class="m7520_22" inheritrange="0"/>
    <position name="left_ankle_pitch_joint" joint="left_ankle_pitch_joint" class="ankle" inheritrange="0"/>
    <position name="left_ankle_roll_joint" joint="left_ankle_roll_joint" class="ankle" inheritrange="0"/>
    <position name="right_hip_pitch_joint" joint="right_hip_pitch_joint" class="m7520_14" inheritrange="0"/>
    <position name="right_hip_roll_joint" joint="right_hip_roll_joint" class="m7520_22" inheritrange="0"/>
    <position name="right_hip_yaw_joint" joint="right_hip_yaw_joint" class="m7520_14" inheritrange="0"/>
    <position name="right_knee_joint" joint="right_knee_joint" class="m7520_22" inheritrange="0"/>
    <position name="right_ankle_pitch_joint" joint="right_ankle_pitch_joint" class="ankle" inheritrange="0"/>
    <position name="right_ankle_roll_joint" joint="right_ankle_roll_joint" class="ankle" inheritrange="0"/>
    <position name="waist_yaw_joint" joint="waist_yaw_joint" class="m7520_14" inheritrange="0"/>
    <position name="left_shoulder_pitch_joint" joint="left_shoulder_pitch_joint" class="m5020" inheritrange="0"/>
    <position name="left_shoulder_roll_joint" joint="left_shoulder_roll_joint" class="m5020" inheritrange="0"/>
    <position name="left_shoulder_yaw_joint" joint="left_shoulder_yaw_joint" class="m5020" inheritrange="0"/>
    <position name="left_elbow_joint" joint="left_elbow_joint" class="m5020" inheritrange="0"/>
    <position name="left_wrist_roll_joint" joint="left_wrist_roll_joint" class="m5020" inheritrange="0"/>
    <position name="right_shoulder_pitch_joint" joint="right_shoulder_pitch_joint" class="m5020" inheritrange="0"/>
    <position name="right_shoulder_roll_joint" joint="right_shoulder_roll_joint" class="m5020" inheritrange="0"/>
    <position name="right_shoulder_yaw_joint" joint="right_shoulder_yaw_joint" class="m5020" inheritrange="0"/>
    <position name="right_elbow_joint" joint="right_elbow_joint" class="m5020" inheritrange="0"/>
    <position name="right_wrist_roll_joint" joint="right_wrist_roll_joint" class="m5020" inheritrange="0"/>
  </actuator>
</mujoco>
