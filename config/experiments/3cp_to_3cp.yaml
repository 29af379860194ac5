# Same-domain: three-link cart-pole -> longer, heavier links. The source policy is LQR: policy
# gradient from theta = 0 does not balance the three-link system within any budget we tried
# (its LQR gains are in the thousands).
name: 3cp_to_3cp
kind: same_domain
description: three-link cart-pole -> links 20% longer and heavier
source:
  system: three_link_cart_pole
target:
  system: three_link_cart_pole
  params: {link1_mass: 0.36, link2_mass: 0.24, link3_mass: 0.12, link1_length: 0.6, link2_length: 0.48, link3_length: 0.36}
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
