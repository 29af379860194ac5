# Same-domain: quadrotor -> a heavier quadrotor with a longer arm (and larger inertias), and a
# reward that weighs attitude errors more.
name: qr_to_qr
kind: same_domain
description: OS4-like quadrotor -> arm 0.30 m, mass 0.65 kg, inertias x1.4
source:
  system: quadrotor
target:
  system: quadrotor
  params: {arm_length: 0.30, mass: 0.65, inertia_x: 0.00872, inertia_y: 0.00872, inertia_z: 0.0157}
  Q: [20, 20, 10, 0.1, 0.1, 0.1]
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
  # The improvement explores with σ = 0.03 N (core/pg.py, PGConfig.sigma): the line-8 σ = 0.3 N is 60 % of the
  # 0.5 N action limit, so exploring actions saturate and NPG stalled (from π*_S at log10 J/J* 0.04-0.11,
  # from θ = 0 at 1.6-1.8); with it, ≤ 0.025 from both on dev seeds 1000-1007
  improve: {iterations: 40, rollouts: 50, method: npg, accept: 10, step_size: 3.0, grow: 2.0, sigma: 0.03}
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
