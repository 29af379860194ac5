# Simulator node for cart_pole: `ros2 run maxdt_ros simulator --ros-args --params-file <this> -r __ns:=/sim`.
# `/**/simulator` matches a node named simulator in any namespace. Physical parameters below are the
# defaults; change any of them (unknown names are refused, non-positive masses/lengths too).
/**/simulator:
  ros__parameters:
    system: cart_pole
    mode: lockstep          # lockstep (one dt per CommandBatch) | freerun (timer at 1/dt, Float64MultiArray)
    batch_size: 1           # environments before the first reset (a reset sets n)
    dt: 0.0                 # 0: the system's default (0.02 s)
    substeps: 0             # 0: the system's default RK4 sub-steps
    joint_states_rate: 50.0 # lock-step: at most this many joint_states/imu per second
    observe: ""             # another sensor convention (maxdt_ros.core.systems.observe), e.g. '{state: [[theta, -deg], [x, 100], [theta_dot, -deg], [x_dot, 100]]}'
    params:
      cart_mass: 1.0
      pole_mass: 0.1
      pole_half_length: 0.5
      gravity: 9.8
      cart_friction: 0.0
      pole_friction: 0.0
