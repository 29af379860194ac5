# Same-domain, another sensor convention: qr_to_qr (OS4-like quadrotor -> a heavier one with a longer arm)
# where the target's flight controller calls another arm the front: its body frame is the model's turned
# by 90 degrees about +z (task option `observe: {yaw_turn: 90}`, maxdt_ros.core.systems.observe). Its
# roll is the model's pitch, its pitch minus the model's roll, and its rotor numbering turns with the
# frame (its rotor 1 is the model's rotor 4), so its rotors 1 and 3 spin the other way and a yaw torque
# command has the other sign. π*_S as it is fails here: an aligner must find the convention.
name: qr_to_qr_remapped
kind: same_domain
description: OS4-like quadrotor -> arm 0.30 m, mass 0.65 kg, inertias x1.4, body frame turned 90 deg about yaw
source:
  system: quadrotor
target:
  system: quadrotor
  params: {arm_length: 0.30, mass: 0.65, inertia_x: 0.00872, inertia_y: 0.00872, inertia_z: 0.0157}
  # Q, start_spread and action_limit stay in the model's frame and are turned with it
  Q: [20, 20, 10, 0.1, 0.1, 0.1]
  observe: {yaw_turn: 90}
source_policy:
  method: pg
  sigma: 0.3
  pg: {iterations: 40, rollouts: 100, step_size: 1.0}
  horizons: [10, 20, 40, 80, 150]
transfer:
  aligner: {name: dynamics}
  center: false
  target_trace_horizon: 25
  n_source: 20
  n_target: 10
  k: 4
  m: 20
  init_repeats: 3
  sigma: 0.3
  random_scale: 0.5
  init_start: zero
  init: {iterations: 10, rollouts: 60, step_size: 0.3}
  # lines 9-11: natural G(PO)MDP under the acceptance rule (core/pg.py; chosen on dev seeds 1000-1004,
  # benchmarks/bench_improve.py): 10 of the rollouts test each candidate on fixed starts
  # The improvement explores with σ = 0.03 N (core/pg.py, PGConfig.sigma): the line-8 σ = 0.3 N is 60 % of the
  # 0.5 N action limit, so exploring actions saturate and NPG stalled (from π*_S at log10 J/J* 0.04-0.11,
  # from θ = 0 at 1.6-1.8); with it, ≤ 0.025 from both on dev seeds 1000-1007
  improve: {iterations: 40, rollouts: 50, method: npg, accept: 10, step_size: 3.0, grow: 2.0, sigma: 0.03}
# the true convention (the target's observed coordinates from the source's): components in a frame
# turned by +90 degrees about z, v' = Rz(90)^T v
oracle:
  pairs:
    - [pitch, roll, 1.0]
    - [roll, pitch, -1.0]
    - [yaw, yaw, 1.0]
    - [pitch_rate, roll_rate, 1.0]
    - [roll_rate, pitch_rate, -1.0]
    - [yaw_rate, yaw_rate, 1.0]
  reasons:
    roll: the turned x axis is the model's +y (left), so a rotation about it is the model's pitch
    pitch: the turned y axis is the model's -x (rear), so a rotation about it is minus the model's roll
    yaw: the turn is about z, so the heading and its axis are the model's
    rates: the body rates turn as the angles do (same factors)
    scale: both tasks are in radians and rad/s; the turn changes no unit
aligners:
  uma: {}
  gw: {}
  # a user who knows the frame is turned about z can name the heading
  anchored: {pairs: [[yaw, yaw, 1.0]]}
evaluation: {starts: 150, seed: 12345}
seeds: 10
quick:
  seeds: 2
  source_policy: {pg: {iterations: 12}}
  transfer: {n_source: 8, n_target: 4, m: 10, init: {iterations: 3}, improve: {iterations: 8, rollouts: 20}}
  evaluation: {starts: 30}
