# Mass-spring-damper -> heavier, stiffer one (sm_to_sm, the paper-scale budgets of its scenario file) as a graph: 3 simulators, 3 learners, alignment.
# `maxdt run demo` (or `make demo`); under a minute here. Keys: see maxdt_ros/ros/orchestrator/experiment.py (GraphExperiment).
name: demo
description: MAXDT-PG over the ROS 2 graph on the same-domain mass-spring-damper scenario, the scenario's budgets
scenario: sm_to_sm          # config/experiments/sm_to_sm.yaml
quick: false                # the full scenario budgets (quick: true for the small ones)
overrides: {}               # deep-merged into the scenario, e.g. {transfer: {m: 10}}
seed: 0
baseline: true              # also PG from the same random θ on a third simulator, same budget
baseline_init: random
evaluate: true
timeouts: {startup: 60, step: 10, run: 170}
# Placement: namespaces and extra parameters per node; `external: true` = started elsewhere, only waited for.
nodes:
  source_sim: {namespace: /source_sim}
  target_sim: {namespace: /target_sim}
  baseline_sim: {namespace: /baseline_sim}
  alignment: {namespace: /alignment}
  source_learner: {namespace: /source}
  target_learner: {namespace: /target}
  baseline_learner: {namespace: /baseline}
