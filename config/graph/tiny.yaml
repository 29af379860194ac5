# The smallest graph run (tests, smoke checks): sm_to_sm with a handful of iterations.
name: tiny
description: MAXDT-PG over the graph, sm_to_sm, minimal budgets
scenario: sm_to_sm
quick: true
overrides:
  source_policy: {pg: {iterations: 3, rollouts: 10}}
  transfer: {n_source: 6, n_target: 4, m: 4, init_repeats: 1, init: {iterations: 2}, improve: {iterations: 2, rollouts: 6, accept: 2}}
  evaluation: {starts: 8}
seed: 0
baseline: true
# stop_sigint: the grace before SIGTERM when the run stops its nodes; 3 s (the default) was not
# always enough for the alignment node's exit on a machine at load 8 (seen once in a test run)
timeouts: {startup: 60, step: 10, run: 120, stop_sigint: 10}
