# Same-domain: mass-spring-damper -> a heavier, stiffer, less damped one with another reward.
# The paper varies M, K and b (its appendix values are not public); these are chosen: target
# natural frequency 0.87 rad/s vs 1.0, damping ratio 0.06 vs 0.25.
name: sm_to_sm
kind: same_domain
description: mass-spring-damper (M=1, K=1, b=0.5) -> (M=2, K=1.5, b=0.2), Q doubled on velocity
source:
  system: mass_spring_damper
target:
  system: mass_spring_damper
  params: {mass: 2.0, spring: 1.5, damping: 0.2}
  Q: [1.0, 0.2]
source_policy:
  method: pg
  sigma: 2.0
  pg: {iterations: 80, rollouts: 100, step_size: 0.3, step_decay: 0.05}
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
  sigma: 1.0
  random_scale: 1.0
  init: {iterations: 30, rollouts: 60, step_size: 0.3}
  # lines 9-11: natural G(PO)MDP under the acceptance rule (core/pg.py; chosen on dev seeds 1000-1004,
  # benchmarks/bench_improve.py): 10 of the rollouts test each candidate on fixed starts
  improve: {iterations: 40, rollouts: 50, method: npg, accept: 10, step_size: 3.0, grow: 2.0}
# Aligner rows beside the default one (transfer.aligner): the paper's UMA, Gromov-Wasserstein, and
# anchored with a few corresponding coordinates a user could name (position pairs only)
aligners:
  uma: {}
  gw: {}
  anchored: {pairs: [[x, x, 1.0]]}
evaluation: {starts: 150, seed: 12345}
seeds: 10
quick:
  seeds: 2
  source_policy: {pg: {iterations: 30}}
  transfer: {n_source: 8, n_target: 4, m: 10, init: {iterations: 10}, improve: {iterations: 8, rollouts: 20}}
  evaluation: {starts: 30}
