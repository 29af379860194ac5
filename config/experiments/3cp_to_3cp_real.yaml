# A lab bench, not an ideal plant (maxdt_ros.core.systems.conditions): the shipped pair with the
# target stepped through an actuation delay, sensor noise and a disturbance that no method is told
# about. J* is the best linear policy under these conditions found with full knowledge (the LQR of
# the delay-augmented linearisation projected to a static output feedback, then L-BFGS on the
# evaluation J with its fixed starts and noise: maxdt_ros.core.reference), computed once and cached.
# Levels: a triple inverted pendulum on a cart, encoders on every joint, 100 Hz loop.
# Same-domain: three-link cart-pole -> longer, heavier links. The source policy is LQR: policy
# gradient from theta = 0 does not balance the three-link system within any budget we tried
# (its LQR gains are in the thousands).
name: 3cp_to_3cp_real
kind: same_domain
description: three-link cart-pole -> links 20% longer and heavier, 2 steps delay, 3-5 % sensor noise, 0.2 N disturbance
source:
  system: three_link_cart_pole
target:
  system: three_link_cart_pole
  params: {link1_mass: 0.36, link2_mass: 0.24, link3_mass: 0.12, link1_length: 0.6, link2_length: 0.48, link3_length: 0.36}
  # two 10 ms steps between a command and the cart's motor (a 100 Hz loop behind a fieldbus)
  actuation_delay: 2
  # 3 % of the start half-width on positions, 5 % on velocities: x, x_dot, then theta_i, theta_i_dot
  sensor_noise: [0.0015, 0.0025, 0.0006, 0.001, 0.0006, 0.001, 0.0006, 0.001]
  # a random force of sigma = 0.2 N each step on the cart (0.4 % of the 50 N limit)
  disturbance: 0.2
  # (the chain's gains are in the thousands, so this little noise moves the cart: the J* policy
  # itself ends outside the start region in about three quarters of the evaluation starts
  # (metrics.success on the true state, "ends inside the start region": 0.26 for J*, 0 for every
  # row that learns; the cost ratio is the measure)
source_policy:
  method: lqr
  sigma: 3.0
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
# Aligner rows beside the default one (transfer.aligner): the paper's UMA, Gromov-Wasserstein, and
# anchored with a few corresponding coordinates a user could name (position pairs only)
aligners:
  uma: {}
  gw: {}
  anchored: {pairs: [[theta1, theta1, 1.0], [theta2, theta2, 1.0], [theta3, theta3, 1.0]]}
# The rows and seeds: the three-link chain is most of the suite's stepping (a row costs about the
# same as any other, ~10 min of this 2-core machine per seed under load), so this scenario runs
# the rows the judgement needs (the no-source rows, the control, the default transfer, the ideal)
# on 4 seeds; `rows:` and `seeds:` here, or `maxdt experiments --seeds 10`, run more.
rows: [random, zero, budget_matched, ars, model_lqr, model_arx, control, source_as_is, transfer, ideal]
evaluation: {starts: 50, seed: 12345}  # 50, not 150: a 3-link rollout is costly
seeds: 4
quick:
  seeds: 2
  source: {horizon: 100}
  target: {horizon: 100}
  transfer: {n_source: 4, n_target: 2, m: 6, init_repeats: 2, init: {iterations: 2}, improve: {iterations: 4, rollouts: 12, accept: 4}}
  evaluation: {starts: 20}
