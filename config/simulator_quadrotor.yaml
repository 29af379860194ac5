# Simulator node for quadrotor: `ros2 run maxdt_ros simulator --ros-args --params-file <this> -r __ns:=/sim`.
# `/**/simulator` matches a node named simulator in any namespace. Physical parameters below are the
# defaults; change any of them (unknown names are refused, non-positive masses/lengths too).
/**/simulator:
  ros__parameters:
    system: quadrotor
    mode: lockstep          # lockstep (one dt per CommandBatch) | freerun (timer at 1/dt, Float64MultiArray)
    batch_size: 1           # environments before the first reset (a reset sets n)
    dt: 0.0                 # 0: the system's default (0.02 s)
    substeps: 0             # 0: the system's default RK4 sub-steps
    joint_states_rate: 50.0 # lock-step: at most this many joint_states/imu per second
    observe: ""             # another sensor convention (maxdt_ros.core.systems.observe), e.g. '{yaw_turn: 90}' (body frame turned 90 deg about z)
    params:
      mass: 0.52
      arm_length: 0.232
      inertia_x: 0.006228
      inertia_y: 0.006228
      inertia_z: 0.01121
      rotor_inertia: 6.01e-05
      thrust_factor: 3.13e-05
      drag_factor: 7.5e-07
      gravity: 9.81
