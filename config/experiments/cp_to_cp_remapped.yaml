# Same-domain, another sensor convention: cp_to_cp (cart-pole -> a heavier, longer cart-pole) where the
# target's driver reports its state in its own order and units: the pole encoder first, in degrees and
# counted the other way round (positive when the pole leans towards -x), then the cart in centimetres.
# The robot is the same as cp_to_cp's target; only what its driver publishes differs (task option
# `observe`, maxdt_ros.core.systems.observe). π*_S as it is fails here: an aligner must find the convention.
name: cp_to_cp_remapped
kind: same_domain
description: cart-pole (m_c=1, m_p=0.1, l=0.5) -> (m_c=1.5, m_p=0.2, l=0.7) observed as [-theta deg, x cm, -theta_dot deg/s, x_dot cm/s]
source:
  system: cart_pole
target:
  system: cart_pole
  params: {cart_mass: 1.5, pole_mass: 0.2, pole_half_length: 0.7}
  # observed coordinate i = scale x the model's coordinate (the task's Q, start_spread, action_limit
  # stay in the model's SI units and are transformed with it); the force is unchanged (newtons)
  observe:
    state: [[theta, -deg], [x, 100], [theta_dot, -deg], [x_dot, 100]]
source_policy:
  method: pg
  sigma: 3.0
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
  sigma: 3.0
  random_scale: 1.0
  init: {iterations: 10, rollouts: 60, step_size: 0.3}
  # lines 9-11: natural G(PO)MDP under the acceptance rule (core/pg.py; chosen on dev seeds 1000-1004,
  # benchmarks/bench_improve.py): 10 of the rollouts test each candidate on fixed starts
  improve: {iterations: 40, rollouts: 50, method: npg, accept: 10, step_size: 3.0, grow: 2.0}
# the true convention (the target's observed coordinates from the source's): each observed coordinate is
# one model coordinate times a unit factor and a sign; the dynamics differ as in cp_to_cp (identity there)
oracle:
  pairs:
    - [theta, theta, -57.29577951308232]
    - [x, x, 100.0]
    - [theta_dot, theta_dot, -57.29577951308232]
    - [x_dot, x_dot, 100.0]
  reasons:
    theta: the driver reports the pole angle in degrees (x 180/pi) and counts it positive when the pole leans
      towards -x, the model's theta leans towards +x (sign -1)
    x: the cart position in centimetres (x 100), same direction as the model's x
    theta_dot: the time derivative of the reported angle, so the same factor as theta (-180/pi, deg/s)
    x_dot: the time derivative of the reported position, cm/s (x 100)
    order: the driver lists the pole before the cart; pairs name coordinates, so the order is in the names
aligners:
  uma: {}
  gw: {}
  # a user who knows the encoder's unit and sign can name that one pair
  anchored: {pairs: [[theta, theta, -57.29577951308232]]}
evaluation: {starts: 150, seed: 12345}
seeds: 10
quick:
  seeds: 2
  source_policy: {pg: {iterations: 15}}
  transfer: {n_source: 8, n_target: 4, m: 10, init: {iterations: 3}, improve: {iterations: 8, rollouts: 20}}
  evaluation: {starts: 30}
