# Locomotion controller (agile_nav/control): SRB MPC + whole-body QP. Read by the `controller` node
# (ROS parameters) and by the harness / benchmarks (agile_nav.params.load_config).
controller:
  ros__parameters:
    # run a step only when odometry of the joint state's stamp is in (else use the latest odometry)
    wait_for_odom: true
    # odometry older than this (sim s) than the joint state: no step, a warning
    odom_max_age: 0.05
    # control steps between diagnostics updates
    diagnostics_every: 250
    # where the state comes from: ground_truth (an estimator later)
    state_source: ground_truth
    # control period [s] (the WBC runs every period)
    control_dt: 0.002
    # MPC re-solve period [s] (0.01 = 100 Hz)
    mpc_period: 0.01
    # MPC re-solve period while standing [s] (4 feet = twice the QP size; 0.04 oscillated)
    mpc_period_stand: 0.02
    # MPC steps
    mpc_horizon: 10
    # MPC steps while standing (all feet down: a short horizon suffices)
    mpc_horizon_stand: 5
    # MPC step length [s]
    mpc_dt: 0.04
    # MPC state weights: roll pitch yaw, x y z, wx wy wz, vx vy vz
    mpc_weights: [20.0, 20.0, 10.0, 2.0, 2.0, 50.0, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0]
    # MPC weight on squared foot forces
    mpc_force_weight: 1.0e-05
    # friction coefficient used by MPC and WBC (the sim's feet have 0.8)
    mu: 0.6
    # max normal force per foot in the MPC [N]
    fz_max: 150.0
    # fold joint torque limits into the MPC force bounds (current leg Jacobians)
    mpc_torque_limits: true
    # joint torque limit [N m]
    torque_limit: 33.5
    # trunk height reference while walking/standing [m]
    body_height: 0.29
    # trot cycle [s]; legged_control's 0.6 s also works with mpc_dt 0.05, mpc_horizon 12
    gait_period: 0.4
    # trot stance fraction
    gait_duty: 0.5
    # fast (flying) trot cycle [s]
    fast_gait_period: 0.4
    # fast trot stance fraction (< 0.5 gives a flight phase: flying trot)
    fast_gait_duty: 0.4
    # planar speed above which the fast trot is used [m/s]
    fast_gait_speed: 1.0
    # body lateral speed above which the fast trot is not used [m/s]
    fast_gait_max_lateral: 0.5
    # auto: walk when commanded, stand when still; walk: always trot; stand
    gait_mode: auto
    # time with a zero command before walking stops [s]
    stand_still_time: 0.3
    # swing-foot apex height [m]
    swing_apex: 0.08
    # capture-point gain on (v - v_des) in the foothold [s]
    swing_feedback: 0.1
    # max foothold offset from the hip, x and y [m]
    foothold_reach: [0.2, 0.12]
    # swing-foot task stiffness [1/s^2]
    swing_kp: 1700.0
    # swing-foot task damping [1/s]
    swing_kd: 50.0
    # WBC weight: contact forces vs MPC
    wbc_w_force: 1.0
    # WBC weight: base acceleration vs MPC plan
    wbc_w_base: 0.0
    # WBC weight: swing-foot acceleration
    wbc_w_swing: 5.0
    # velocity ellipse semi-axis, body x [m/s]
    v_max_x: 1.5
    # velocity ellipse semi-axis, body y [m/s]
    v_max_y: 0.6
    # max yaw rate command [rad/s]
    w_max: 2.0
    # reference linear acceleration limit [m/s^2]
    accel_lin: 2.0
    # reference angular acceleration limit [rad/s^2]
    accel_ang: 4.0
    # cmd_vel older than this stops the robot [s]
    cmd_timeout: 0.5
    # a trajectory not refreshed for this long stops the robot [s]
    trajectory_timeout: 1.0
    # velocity safety constraint h_s in the MPC (and reference clamp)
    safety_enabled: true
    # h_s weight lambda_1 on planar speed squared
    safety_l1: 1.0
    # h_s weight lambda_theta on yaw rate squared
    safety_ltheta: 0.3
    # h_s threshold h_th
    safety_threshold: 3.0      # planar speed alone up to 1.73 m/s; 1.5 m/s leaves 1.58 rad/s
    # trunk below this height = fallen [m]
    fall_height: 0.14
    # roll or pitch beyond this = fallen [rad]
    fall_tilt: 0.9
    # joint damping [N m s/rad] after a fall
    damping_kd: 1.0
    # robot MJCF (empty: agile_nav/robot/a1.xml)
    mjcf_path: ''
    # run numpy's OpenBLAS on one thread (small matrices; 3-6x faster here)
    blas_single_thread: true
