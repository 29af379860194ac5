# The first thing to run (`make demo` = `maxdt run demo`): cart-pole -> a heavier, longer cart-pole
# (cp_to_cp, its full budgets) as a ROS 2 graph of nine processes: four simulators, the source,
# target, baseline and control learners, the alignment node. Three rows of the suite's table
# against the target episodes they spend: the default transfer, the control and the best row that
# uses no source (PG from θ = 0: on dev seeds 1000-1002 neither it nor budget-matched PG balances
# the pole, and θ = 0 gets there in fewer episodes). Keys: maxdt_ros/ros/orchestrator/experiment.py.
name: demo
description: the default transfer, the control and PG from θ = 0 over the ROS 2 graph, cp_to_cp with its budgets
scenario: cp_to_cp          # config/experiments/cp_to_cp.yaml
quick: false                # the full scenario budgets (quick: true for the small ones)
overrides: {}               # deep-merged into the scenario, e.g. {transfer: {m: 10}}
row: transfer               # the default transfer row (docs/results.md "How a row is judged"); any graph row works
control: true               # also the control row (Algorithm 1 with χ_S = 0) on a simulator of its own
seed: 0
baseline: true              # also PG with no source on a third simulator, same improvement budget
baseline_init: zero         # the best no-source row of cp_to_cp's dev seeds (random: the random θ)
evaluate: true
timeouts: {startup: 60, step: 10, run: 300}
# Placement: namespaces and extra parameters per node; `external: true` = started elsewhere, only waited for.
nodes:
  source_sim: {namespace: /source_sim}
  target_sim: {namespace: /target_sim}
  baseline_sim: {namespace: /baseline_sim}
  control_sim: {namespace: /control_sim}
  alignment: {namespace: /alignment}
  # π*_S from the in-process suite's cache ($MAXDT_CACHE or ~/.cache/maxdt_ros/source_policies, the
  # suite's key) when it is there; otherwise trained through source_sim and written there (results.json:
  # source_policy.from = cache | trained)
  source_learner: {namespace: /source, parameters: {source_policy_cache: true}}
  target_learner: {namespace: /target}
  baseline_learner: {namespace: /baseline}
  control_learner: {namespace: /control}
