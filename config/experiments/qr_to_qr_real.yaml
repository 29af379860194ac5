# A lab bench, not an ideal plant (maxdt_ros.core.systems.conditions): the shipped pair with the
# target stepped through an actuation delay, sensor noise and a disturbance that no method is told
# about. J* is the best linear policy under these conditions found with full knowledge (the LQR of
# the delay-augmented linearisation projected to a static output feedback, then L-BFGS on the
# evaluation J with its fixed starts and noise: maxdt_ros.core.reference), computed once and cached.
# Levels: a small quadrotor on a gimbal test stand, IMU attitude estimate, ESC-driven rotors.
# Same-domain: quadrotor -> a heavier quadrotor with a longer arm (and larger inertias), and a
# reward that weighs attitude errors more.
name: qr_to_qr_real
kind: same_domain
description: OS4-like quadrotor -> arm 0.30 m, mass 0.65 kg, inertias x1.4, 1 step delay, 20 ms rotor lag, 2-5 % sensor noise, 0.01 N thrust ripple
source:
  system: quadrotor
target:
  system: quadrotor
  params: {arm_length: 0.30, mass: 0.65, inertia_x: 0.00872, inertia_y: 0.00872, inertia_z: 0.0157}
  Q: [20, 20, 10, 0.1, 0.1, 0.1]
  # one 20 ms step: the radio/ESC link and the attitude estimator's latency
  actuation_delay: 1
  # rotor spin-up: a first-order lag of 20 ms (small brushless rotors: 20-50 ms)
  actuator_lag: 0.02
  # 2 % of the 0.1 start half-width on the estimated angles (0.11 deg), 5 % on the gyro rates
  sensor_noise: [0.002, 0.002, 0.002, 0.005, 0.005, 0.005]
  # thrust ripple: sigma = 0.01 N per rotor each step (2 % of the 0.5 N limit)
  disturbance: 0.01
source_policy:
  method: pg
  sigma: 0.3
  pg: {iterations: 40, rollouts: 100, step_size: 1.0}
  horizons: [10, 20, 40, 80, 150]
transfer:
  # the default aligner: dynamics-consistent alignment, chosen on seeds 1000-1002 (docs/method.md, "Aligners");
  # the paper's UMA is the row `uma` (set `aligner: uma` here to make it the default)
  aligner: {name: dynamics}
  # linear χ_S (goal maps to goal) from short random target traces (H_T = 25 steps) that stay
  # near the start region: measured better than centred alignment on full-length traces
  center: false
  target_trace_horizon: 25
  n_source: 20
  n_target: 10
  k: 4
  m: 20
  init_repeats: 3
  sigma: 0.3
  random_scale: 0.5
  # line 8 starts from θ = 0, not from the random θ: from a random θ (scale 0.5) even the ideal row
  # (tracking the target's own LQR trajectories) ends at J(θ0) ≈ −49 (J* −0.011, success 0) within the
  # budget, so no mapping could be seen (measured on seeds 1000-1001). The random row keeps the random θ.
  init_start: zero
  # line 8: 10 iterations per stage of the target's horizon curriculum (transfer.DEFAULT_CURRICULA)
  init: {iterations: 10, rollouts: 60, step_size: 0.3}
  # lines 9-11: natural G(PO)MDP under the acceptance rule (core/pg.py; chosen on dev seeds 1000-1004,
  # benchmarks/bench_improve.py): 10 of the rollouts test each candidate on fixed starts
  # The improvement explores with σ = 0.05 N (core/pg.py, PGConfig.sigma): the line-8 σ = 0.3 N is 60 % of the
  # 0.5 N action limit, so exploring actions saturate and NPG stalled (from π*_S at log10 J/J* 0.04-0.11,
  # from θ = 0 at 1.6-1.8); with it, ≤ 0.02 from both on dev seeds 1000-1007 (0.03 explored too little under
  # sensor and process noise: 0.02-0.05 from π*_S; shrink 0.7 instead of 0.5: from π*_S max 0.025 -> 0.019)
  improve: {iterations: 40, rollouts: 50, method: npg, accept: 10, step_size: 3.0, grow: 2.0, sigma: 0.05, shrink: 0.7}
# Aligner rows beside the default one (transfer.aligner): the paper's UMA, Gromov-Wasserstein, and
# anchored with a few corresponding coordinates a user could name (position pairs only)
aligners:
  uma: {}
  gw: {}
  anchored: {pairs: [[roll, roll, 1.0], [pitch, pitch, 1.0], [yaw, yaw, 1.0]]}
evaluation: {starts: 150, seed: 12345}
seeds: 10
quick:
  seeds: 2
  source_policy: {pg: {iterations: 12}}
  transfer: {n_source: 8, n_target: 4, m: 10, init: {iterations: 3}, improve: {iterations: 8, rollouts: 20}}
  evaluation: {starts: 30}
