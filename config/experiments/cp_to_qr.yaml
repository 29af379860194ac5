# Cross-domain: cart-pole (4 states, 1 force) -> quadrotor (6 states, 4 rotor forces).
name: cp_to_qr
kind: cross_domain
description: cart-pole -> OS4-like quadrotor
source:
  system: cart_pole
target:
  system: quadrotor
source_policy:
  method: pg
  sigma: 3.0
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
  improve: {iterations: 40, rollouts: 50, method: npg, accept: 10, step_size: 3.0, grow: 2.0}
# The reference mapping (Taylor, Stone & Liu 2007's hand-coded inter-task mapping), chosen once by
# reasoning about the two systems, not on results. Target coordinates no pair names map to 0 (the goal).
oracle:
  pairs:
    - [theta, roll, 1.0]
    - [theta_dot, roll_rate, 1.0]
    - [theta, pitch, 1.0]
    - [theta_dot, pitch_rate, 1.0]
  reasons:
    tilt: roll and pitch are the quadrotor's tilts, each driven back to level by a control torque as the
      pole's angle is by the cart force; their rates follow the pole's rate
    yaw: the cart-pole has no heading-like coordinate; yaw and its rate track the goal (0)
    cart: the cart position and velocity have no attitude counterpart and are not mapped
    scale: 1 = the ratio of the angles' start spreads (0.1 rad / 0.1 rad); both systems step 0.02 s, so the
      rates take the same factor and each reflected rate is the time derivative of the reflected angle
# Aligner rows beside the default one (transfer.aligner): the paper's UMA, Gromov-Wasserstein, and
# anchored with a few corresponding coordinates a user could name (position pairs only)
aligners:
  uma: {}
  gw: {}
  anchored: {pairs: [[theta, roll, 1.0], [theta, pitch, 1.0]]}
evaluation: {starts: 150, seed: 12345}
seeds: 10
quick:
  seeds: 2
  source_policy: {pg: {iterations: 15}}
  transfer: {n_source: 8, n_target: 4, m: 10, init: {iterations: 3}, improve: {iterations: 8, rollouts: 20}}
  evaluation: {starts: 30}
