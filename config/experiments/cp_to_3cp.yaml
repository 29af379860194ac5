# Cross-domain: cart-pole (4 states) -> three-link cart-pole (8 states).
name: cp_to_3cp
kind: cross_domain
description: cart-pole -> three-link cart-pole (default parameters)
source:
  system: cart_pole
target:
  system: three_link_cart_pole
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
  n_source: 10
  n_target: 5
  k: 4
  stride: 2
  m: 10
  init_repeats: 3
  sigma: 3.0
  random_scale: 1.0
  # line 8: 10 iterations per stage of the target's horizon curriculum (transfer.DEFAULT_CURRICULA)
  init: {iterations: 10, rollouts: 30, step_size: 0.3}
  # lines 9-11: natural G(PO)MDP under the acceptance rule (core/pg.py; chosen on dev seeds 1000-1004,
  # benchmarks/bench_improve.py): 10 of the rollouts test each candidate on fixed starts
  improve: {iterations: 30, rollouts: 30, method: npg, accept: 10, step_size: 3.0, grow: 2.0}
# The reference mapping (Taylor, Stone & Liu 2007's hand-coded inter-task mapping), chosen once by
# reasoning about the two systems, not on results.
oracle:
  pairs:
    - [x, x, 0.25]
    - [x_dot, x_dot, 0.5]
    - [theta, theta1, 0.2]
    - [theta, theta2, 0.2]
    - [theta, theta3, 0.2]
    - [theta_dot, theta1_dot, 0.4]
    - [theta_dot, theta2_dot, 0.4]
    - [theta_dot, theta3_dot, 0.4]
  reasons:
    cart: both carts are the same kind of body pushed by the same kind of force
    links: balancing an upright chain is, to first order, balancing one pole with its links in line,
      so every link angle (absolute, from vertical) follows the single pole's angle, every link rate its rate
    scale: the ratio of the positions' start spreads (cart 0.05 / 0.2 m, angles 0.02 / 0.1 rad) maps the
      source start box onto the target's. A reflected trajectory is indexed by steps, and a source step
      (0.02 s) is 2 target steps (0.01 s), so each rate takes twice its position's factor and the reflected
      rate is the time derivative of the reflected position
# Aligner rows beside the default one (transfer.aligner): the paper's UMA, Gromov-Wasserstein, and
# anchored with a few corresponding coordinates a user could name (position pairs only)
aligners:
  uma: {}
  gw: {}
  anchored: {pairs: [[x, x, 0.25], [theta, theta1, 0.2]]}
# The rows and seeds: the three-link chain is most of the suite's stepping (a row costs about the
# same as any other, ~10 min of this 2-core machine per seed under load), so this scenario runs
# the rows the judgement needs (the no-source rows, the control, the default transfer, the ideal)
# on 4 seeds; `rows:` and `seeds:` here, or `maxdt experiments --seeds 10`, run more.
rows: [random, zero, budget_matched, ars, model_lqr, model_arx, control, transfer, ideal]
evaluation: {starts: 50, seed: 12345}  # 50, not 150: a 3-link rollout is costly
seeds: 4
quick:
  seeds: 2
  source_policy: {pg: {iterations: 15}}
  target: {horizon: 100}
  transfer: {n_source: 4, n_target: 2, m: 6, init_repeats: 2, init: {iterations: 2}, improve: {iterations: 4, rollouts: 12, accept: 4}}
  evaluation: {starts: 20}
