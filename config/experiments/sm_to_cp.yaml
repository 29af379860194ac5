# Cross-domain: mass-spring-damper (2 states) -> cart-pole (4 states).
name: sm_to_cp
kind: cross_domain
description: mass-spring-damper -> cart-pole (default parameters)
source:
  system: mass_spring_damper
target:
  system: cart_pole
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
  sigma: 3.0
  random_scale: 1.0
  # line 8: 10 iterations per stage of the target's horizon curriculum (transfer.DEFAULT_CURRICULA)
  init: {iterations: 10, rollouts: 60, step_size: 0.3}
  # lines 9-11: natural G(PO)MDP under the acceptance rule (core/pg.py; chosen on dev seeds 1000-1004,
  # benchmarks/bench_improve.py): 10 of the rollouts test each candidate on fixed starts
  improve: {iterations: 40, rollouts: 50, method: npg, accept: 10, step_size: 3.0, grow: 2.0}
# The reference mapping (Taylor, Stone & Liu 2007's hand-coded inter-task mapping), chosen once by
# reasoning about the two systems, not on results. Target coordinates no pair names map to 0 (the goal).
oracle:
  pairs:
    - [x, theta, 0.1]
    - [x_dot, theta_dot, 0.25]
  reasons:
    x: the mass displacement is what the source controller drives to zero; in the cart-pole the
      coordinate that must be driven to zero first (or the pole falls) is the pole angle
    x_dot: its rate, likewise, is the pole's angular rate
    cart: the cart position and velocity have no source counterpart, so their reference is the goal (0)
    scale: 0.1 = the pole angle's start spread over the mass position's (0.1 rad / 1 m), which maps the
      source start box onto the target's. A reflected trajectory is indexed by steps, and a source step
      (0.05 s) is 2.5 target steps (0.02 s), so the rate takes 0.1 x 2.5 = 0.25 and the reflected rate is
      the time derivative of the reflected angle
# Aligner rows beside the default one (transfer.aligner): the paper's UMA, Gromov-Wasserstein, and
# anchored with a few corresponding coordinates a user could name (position pairs only)
aligners:
  uma: {}
  gw: {}
  anchored: {pairs: [[x, theta, 0.1]]}
evaluation: {starts: 150, seed: 12345}
seeds: 10
quick:
  seeds: 2
  source_policy: {pg: {iterations: 30}}
  transfer: {n_source: 8, n_target: 4, m: 10, init: {iterations: 3}, improve: {iterations: 8, rollouts: 20}}
  evaluation: {starts: 30}
