<!--
  The shared cart ("truck") of the SSRL truck-pushing task (paper section 5.1, Figs. 7-8).

  A flatbed cart on a ground plane. The front axle turns on a vertical king-pin (turntable
  steering, like a hand wagon) and is turned through a tiller handle that both agents hold;
  the rear wheels are driven through a differential. Each agent has one steering servo on the
  king-pin and one speed servo on the differential, all of equal gain, so the joint settles at
  the average of the two agents' targets: theta = 0.5 (theta_L + theta_F) and
  omega = 0.5 (omega_L + omega_F), the paper's eqs. 16-17 with K = 0.5, out of the physics.

  Units: SI (m, kg, s, N, N m); angles in radians (see <compiler>).
  Frame: the cart's x axis points forward, z up. Heading 0 is world +x.

  Goal markers and arena features are added by tasks/truck.py, which edits this file's XML
  before compiling it, so one model serves every arena.
-->
<mujoco model="truck">
  <compiler angle="radian" autolimits="true"/>

  <!-- implicitfast: velocity servos and joint damping are integrated implicitly, which keeps
       the stiff steering servo stable at a 10 ms step. 10 ms and the elliptic friction cone are
       the cheapest set-up that passes every fidelity test (ssrl/experiments/physics_study.py,
       BENCHMARKS.md); 20 ms changes the servos' step responses. -->
  <option timestep="0.01" integrator="implicitfast" cone="elliptic"/>

  <size memory="2M"/>

  <visual>
    <!-- Off-screen buffer large enough for 1280x720 videos. -->
    <global offwidth="1280" offheight="720" azimuth="135" elevation="-35"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <map znear="0.01" zfar="200"/>
  </visual>

  <asset>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1="0.62 0.76 0.92"
             rgb2="0.95 0.97 1.0" width="512" height="512"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.82"
             rgb2="0.74 0.77 0.74" width="512" height="512" mark="edge" markrgb="0.6 0.62 0.6"/>
    <material name="ground" texture="grid" texrepeat="20 20" reflectance="0.05"/>
    <material name="chassis" rgba="0.93 0.62 0.18 1"/>
    <material name="metal" rgba="0.35 0.36 0.38 1"/>
    <material name="tyre" rgba="0.12 0.12 0.13 1"/>
    <material name="hub" rgba="0.75 0.75 0.78 1"/>
    <material name="leader" rgba="0.85 0.2 0.2 1"/>
    <material name="follower" rgba="0.2 0.45 0.9 1"/>
  </asset>

  <default>
    <default class="truck">
      <!-- Collision groups: the ground (1) touches everything that collides; the wheels (2)
           touch only the ground. On flat ground the body (deck, axle beams) never touches
           anything (0 contacts in 100,000 random control steps), so it does not collide and
           costs no collision work. Experiment 2's arena (tasks/checkpoints.py) gives it group 4,
           which touches the ground but never the wheels, so a cart in a pit rests on the edge.
           solref: contact time constant 0.01 s; at the 10 ms step MuJoCo's refsafe raises it
           to 2 x timestep = 0.02 s (the tyres sink 0.39 mm at rest instead of 0.26 mm). -->
      <geom contype="0" conaffinity="0" friction="1.0 0.005 0.0001" solref="0.01 1"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="wheel">
        <!-- A thin ellipsoid touches the plane at a single point, so a wheel has no contact
             scrub when the axle turns at rest (a cylinder touches at two points). condim 3:
             sliding friction only, no torsional or rolling resistance. -->
        <geom type="ellipsoid" size="0.15 0.035 0.15" material="tyre" contype="2"
              conaffinity="1" condim="3" mass="1.0"/>
        <!-- armature: rotor inertia that keeps the free wheels well conditioned (kg m^2). -->
        <joint type="hinge" axis="0 1 0" damping="0" armature="0.002"/>
      </default>
      <default class="steer_servo">
        <!-- Per-agent steering servo on the king-pin: kp in N m/rad, kv in N m s/rad.
             Two equal servos: torque = 2 kp (mean target - angle), so it settles at the mean. -->
        <position kp="30" kv="2" ctrlrange="-0.785398163 0.785398163"/>
      </default>
      <default class="drive_servo">
        <!-- Per-agent speed servo on the differential: kv in N m s/rad of mean wheel speed.
             Speed targets in rad/s; ground speed is wheel_radius * omega. -->
        <velocity kv="4" ctrlrange="-3 3"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 30" dir="0.2 0.3 -1" directional="true" castshadow="true"
           diffuse="0.75 0.75 0.75" specular="0.2 0.2 0.2"/>
    <!-- Ground: 40 m x 40 m (half-sizes 20 m). -->
    <geom name="ground" type="plane" size="20 20 0.1" material="ground" contype="1"
          conaffinity="1" friction="1.0 0.005 0.0001"/>

    <!-- Fixed cameras for videos: top-down over the default goals, and an oblique overview. -->
    <camera name="top_down" pos="3.5 3.5 17" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <camera name="overview" pos="-6 -6 9" xyaxes="0.707 -0.707 0 0.38 0.38 0.84" fovy="50"/>

    <!-- Chassis origin: midway between the axles, at axle height. Its ground projection is the
         cart position C of the paper's eq. 19. -->
    <body name="chassis" pos="0 0 0.15" childclass="truck">
      <freejoint name="root"/>
      <!-- Deck: 1.3 m x 0.6 m x 0.08 m, 18 kg. -->
      <geom name="deck" type="box" pos="0 0 0.16" size="0.65 0.3 0.04" material="chassis"
            mass="18"/>
      <geom name="rear_axle_beam" type="capsule" fromto="-0.5 -0.32 0 -0.5 0.32 0" size="0.025"
            material="metal" mass="1"/>
      <geom name="rear_mount" class="visual" type="box" pos="-0.5 0 0.07" size="0.04 0.04 0.06"
            material="metal"/>
      <geom name="front_mount" class="visual" type="cylinder" pos="0.5 0 0.1" size="0.06 0.02"
            material="metal"/>
      <site name="center" pos="0 0 -0.15" size="0.03" rgba="1 1 1 0"/>
      <site name="imu" pos="0 0 0.16" size="0.02" rgba="1 1 1 0"/>
      <camera name="chase" pos="-4.5 0 2.6" xyaxes="0 -1 0 0.45 0 0.89" fovy="55"/>

      <!-- Rear wheels, driven through the differential tendon below. Track 0.76 m. -->
      <body name="rear_left_wheel" pos="-0.5 0.38 0">
        <joint name="rear_left_spin" class="wheel"/>
        <geom name="rear_left_tyre" class="wheel"/>
        <geom name="rear_left_hub" class="visual" type="cylinder" size="0.06 0.037"
              zaxis="0 1 0" material="hub"/>
      </body>
      <body name="rear_right_wheel" pos="-0.5 -0.38 0">
        <joint name="rear_right_spin" class="wheel"/>
        <geom name="rear_right_tyre" class="wheel"/>
        <geom name="rear_right_hub" class="visual" type="cylinder" size="0.06 0.037"
              zaxis="0 1 0" material="hub"/>
      </body>

      <!-- Front axle on the king-pin. Wheelbase (rear axle to king-pin) 1.0 m. -->
      <body name="front_axle" pos="0.5 0 0">
        <!-- Steering angle theta; the range is the agents' (+-pi/4) plus a margin the servos
             never reach, so the limit is never what sets the average. actuatorfrcrange caps the
             summed servo torque at the joint (N m), which keeps the average exact. -->
        <joint name="steer" type="hinge" axis="0 0 1" range="-1.0 1.0" damping="0.5"
               armature="0.01" actuatorfrcrange="-40 40"/>
        <geom name="front_axle_beam" type="capsule" fromto="0 -0.32 0 0 0.32 0" size="0.025"
              material="metal" mass="1.5"/>
        <!-- Tiller handle held by both agents: visual only, it turns with the axle. -->
        <geom name="tiller" class="visual" type="capsule" fromto="0.05 0 0.02 0.9 0 0.55"
              size="0.018" material="metal"/>
        <geom name="handle_bar" class="visual" type="capsule" fromto="0.9 -0.22 0.55 0.9 0.22 0.55"
              size="0.02" material="metal"/>
        <geom name="leader_grip" class="visual" type="capsule" fromto="0.9 0.1 0.55 0.9 0.24 0.55"
              size="0.03" material="leader"/>
        <geom name="follower_grip" class="visual" type="capsule"
              fromto="0.9 -0.24 0.55 0.9 -0.1 0.55" size="0.03" material="follower"/>
        <site name="leader_hand" pos="0.9 0.17 0.55" size="0.035" rgba="0.85 0.2 0.2 1"/>
        <site name="follower_hand" pos="0.9 -0.17 0.55" size="0.035" rgba="0.2 0.45 0.9 1"/>
        <body name="front_left_wheel" pos="0 0.38 0">
          <joint name="front_left_spin" class="wheel"/>
          <geom name="front_left_tyre" class="wheel"/>
          <geom name="front_left_hub" class="visual" type="cylinder" size="0.06 0.037"
                zaxis="0 1 0" material="hub"/>
        </body>
        <body name="front_right_wheel" pos="0 -0.38 0">
          <joint name="front_right_spin" class="wheel"/>
          <geom name="front_right_tyre" class="wheel"/>
          <geom name="front_right_hub" class="visual" type="cylinder" size="0.06 0.037"
                zaxis="0 1 0" material="hub"/>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- Open differential: the tendon's length is the mean rear-wheel angle, so a servo on it
         sets the mean wheel speed and leaves the left-right difference free for turning.
         actuatorfrcrange caps the summed drive torque (N m) below what the tyres can carry
         (about mu * rear load * radius = 1.0 * 110 N * 0.15 m = 16 N m), so the wheels roll
         without slipping. -->
    <fixed name="differential" actuatorfrcrange="-8 8">
      <joint joint="rear_left_spin" coef="0.5"/>
      <joint joint="rear_right_spin" coef="0.5"/>
    </fixed>
  </tendon>

  <actuator>
    <!-- The action vector is (theta_L, omega_L, theta_F, omega_F), in this order. -->
    <position name="leader_steer" class="steer_servo" joint="steer"/>
    <velocity name="leader_drive" class="drive_servo" tendon="differential"/>
    <position name="follower_steer" class="steer_servo" joint="steer"/>
    <velocity name="follower_drive" class="drive_servo" tendon="differential"/>
  </actuator>

  <sensor>
    <framepos name="position" objtype="site" objname="center"/>
    <framexaxis name="forward" objtype="site" objname="center"/>
    <gyro name="gyro" site="imu"/>
    <velocimeter name="velocimeter" site="center"/>
    <jointpos name="steering_angle" joint="steer"/>
    <tendonvel name="wheel_speed" tendon="differential"/>
  </sensor>
</mujoco>
