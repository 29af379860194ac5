# Same-domain: cart-pole -> a cart-pole with a heavier, longer pole and a heavier cart.
# Balancing from perturbed upright starts (a linear policy cannot swing up).
name: cp_to_cp
kind: same_domain
description: cart-pole (m_c=1, m_p=0.1, l=0.5) -> (m_c=1.5, m_p=0.2, l=0.7)
source:
  system: cart_pole
target:
  system: cart_pole
  params: {cart_mass: 1.5, pole_mass: 0.2, pole_half_length: 0.7}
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
  sigma: 3.0
  random_scale: 1.0
  # line 8: 10 iterations per stage of the target's horizon curriculum (transfer.DEFAULT_CURRICULA)
  init: {iterations: 10, rollouts: 60, step_size: 0.3}
  # lines 9-11: natural G(PO)MDP under the acceptance rule (core/pg.py; chosen on dev seeds 1000-1004,
  # benchmarks/bench_improve.py): 10 of the rollouts test each candidate on fixed starts
  improve: {iterations: 40, rollouts: 50, method: npg, accept: 10, step_size: 3.0, grow: 2.0}
# Aligner rows beside the default one (transfer.aligner): the paper's UMA, Gromov-Wasserstein, and
# anchored with a few corresponding coordinates a user could name (position pairs only)
aligners:
  uma: {}
  gw: {}
  anchored: {pairs: [[theta, theta, 1.0]]}
evaluation: {starts: 150, seed: 12345}
seeds: 10
quick:
  seeds: 2
  source_policy: {pg: {iterations: 15}}
  transfer: {n_source: 8, n_target: 4, m: 10, init: {iterations: 3}, improve: {iterations: 8, rollouts: 20}}
  evaluation: {starts: 30}
