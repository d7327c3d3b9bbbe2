<!-- hpcjax walker: a planar port of the paper's OpenSim "dynamic walker" (two legs, prosthetic right knee).
     Axes: x forward, z up; hinge axes along -y keep OpenSim's signs (knee flexion negative).
     Joint order (qpos): pelvis_tx, pelvis_ty, hip_l, knee_l, hip_r, knee_r.
     hpcjax integrates the four free coordinates itself (hips prescribed by the spline below,
     Hunt-Crossley contact and the knee CoordinateLimitForce from the <custom> numbers); MuJoCo's
     own soft contact, joint range and hip servos are only used when C MuJoCo steps this file. -->
<mujoco model="hpc_walker">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0002" gravity="0 0 -9.80665" integrator="implicitfast"/>
  <custom>
    <!-- Hunt-Crossley parameters per surface (OpenSim units) -->
    <numeric name="hc_stiffness" data="10000"/>
    <numeric name="hc_dissipation" data="1"/>
    <numeric name="hc_transition_velocity" data="0.2"/>
    <numeric name="hc_dynamic_friction" data="0.4"/>
    <numeric name="hc_viscous_friction" data="0.4"/>
    <!-- static friction: feet, then knees and hips -->
    <numeric name="hc_static_friction_foot" data="1.2"/>
    <numeric name="hc_static_friction_other" data="0.8"/>
    <!-- knee CoordinateLimitForce: N*m/deg, N*m*s/deg, deg -->
    <numeric name="knee_limit" data="0.5 0.025 5 -140 0"/>
    <!-- knee torque actuator optimal force -->
    <numeric name="knee_optimal_force" data="10"/>
    <!-- prescribed hips: SimmSpline knots every hip_knot_dt seconds over one 1 s period -->
    <numeric name="hip_knot_dt" data="0.02"/>
    <numeric name="hip_l_knots" data="-0.289027 -0.293564 -0.288503 -0.268781 -0.234572 -0.185878 -0.124791 -0.0551524 0.0165806 0.0860447 0.150622 0.208741 0.261101 0.307527 0.347146 0.379784 0.405615 0.424639 0.435983 0.44087 0.440696 0.43703 0.432842 0.430398 0.430398 0.429526 0.426733 0.421148 0.413294 0.400728 0.380133 0.353255 0.321315 0.285885 0.247662 0.207869 0.167203 0.126013 0.0849975 0.044855 0.00575959 -0.0322886 -0.0694641 -0.105767 -0.141372 -0.17558 -0.207345 -0.235619 -0.259181 -0.277158"/>
    <numeric name="hip_r_knots" data="0.429526 0.426733 0.421148 0.413294 0.400728 0.380133 0.353255 0.321315 0.285885 0.247662 0.207869 0.167203 0.126013 0.0849975 0.044855 0.00575959 -0.0322886 -0.0694641 -0.105767 -0.141372 -0.17558 -0.207345 -0.235619 -0.259181 -0.277158 -0.289027 -0.293564 -0.288503 -0.268781 -0.234572 -0.185878 -0.124791 -0.0551524 0.0165806 0.0860447 0.150622 0.208741 0.261101 0.307527 0.347146 0.379784 0.405615 0.424639 0.435983 0.44087 0.440696 0.43703 0.432842 0.430398 0.430398"/>
    <!-- initial state: pelvis_ty, pelvis vx, vy, knee_l, knee_l rate, knee_r, knee_r rate -->
    <numeric name="init_state" data="0.905 1.77 -0.5 -0.205 -3.32 -0.12 -3.58"/>
  </custom>
  <default>
    <joint damping="0" armature="0"/>
    <geom contype="0" conaffinity="0" rgba="0.6 0.6 0.7 1"/>
    <default class="contact">
      <geom type="sphere" size="0.05" contype="1" conaffinity="0" condim="3" friction="0.8 0.005 0.0001"
            solref="0.004 1" rgba="0.9 0.4 0.3 0.5"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 -3 3" dir="0 1 -1"/>
    <geom name="platform" type="plane" size="0 0 0.05" pos="0 0 0.025" contype="0" conaffinity="1" rgba="0.3 0.35 0.4 1"/>
    <body name="pelvis" pos="0 0 0.025">
      <joint name="pelvis_tx" type="slide" axis="1 0 0"/>
      <joint name="pelvis_ty" type="slide" axis="0 0 1"/>
      <!-- OpenSim's pelvis inertia violates the triangle inequality; the pelvis never rotates here -->
      <inertial pos="0 0 0" mass="0.4" diaginertia="1e-4 1e-4 1e-4"/>
      <geom name="hip_l_contact" class="contact" pos="0 0.2 0"/>
      <geom name="hip_r_contact" class="contact" pos="0 -0.2 0"/>
      <body name="thigh_l" pos="0 0.2 0">
        <joint name="hip_l" type="hinge" axis="0 -1 0"/>
        <!-- Izz of the .osim (1.0417e-3) is the in-plane axis (MuJoCo y); off-plane values chosen valid -->
        <inertial pos="0 0 -0.25" mass="0.05" diaginertia="1.0417e-3 1.0417e-3 1e-5"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.015"/>
        <body name="shank_l" pos="0 0 -0.5">
          <joint name="knee_l" type="hinge" axis="0 -1 0" range="-2.44346095279206 0"/>
          <inertial pos="0 0 -0.25" mass="0.05" diaginertia="1.0417e-3 1.0417e-3 1e-5"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.012"/>
          <geom name="knee_l_contact" class="contact" pos="0 0 0"/>
          <geom name="foot_l_contact" class="contact" pos="0 0 -0.45" friction="1.2 0.005 0.0001"/>
        </body>
      </body>
      <body name="thigh_r" pos="0 -0.2 0">
        <joint name="hip_r" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 -0.25" mass="0.05" diaginertia="1.0417e-3 1.0417e-3 1e-5"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.015" rgba="0.3 0.6 0.9 1"/>
        <body name="shank_r" pos="0 0 -0.5">
          <joint name="knee_r" type="hinge" axis="0 -1 0" range="-2.44346095279206 0"/>
          <inertial pos="0 0 -0.25" mass="0.05" diaginertia="1.0417e-3 1.0417e-3 1e-5"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.012" rgba="0.3 0.6 0.9 1"/>
          <geom name="knee_r_contact" class="contact" pos="0 0 0"/>
          <geom name="foot_r_contact" class="contact" pos="0 0 -0.45" friction="1.2 0.005 0.0001"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- knee torque actuators: ctrl = -c with c = K(q - theta_e) + B qdot, torque = 10 ctrl -->
    <motor name="knee_l_motor" joint="knee_l" gear="10"/>
    <motor name="knee_r_motor" joint="knee_r" gear="10"/>
    <!-- hip servos: only for stepping this file with C MuJoCo (hpcjax prescribes the hips exactly) -->
    <position name="hip_l_servo" joint="hip_l" kp="400" kv="4"/>
    <position name="hip_r_servo" joint="hip_r" kp="400" kv="4"/>
  </actuator>
</mujoco>
