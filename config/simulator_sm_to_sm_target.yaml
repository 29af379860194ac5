# Simulator node for the sm_to_sm target task (config/experiments/sm_to_sm.yaml: a heavier,
# stiffer, less damped mass-spring-damper). Used by "Running the nodes" (docs/graph.md) for
# /target_sim and /baseline_sim (the source simulator takes simulator_mass_spring_damper.yaml):
#   ros2 run maxdt_ros simulator --ros-args --params-file <this> -r __ns:=/target_sim
# A learner refuses a simulator whose parameters differ from its scenario's (SimulatorMismatch,
# naming both values).
/**/simulator:
  ros__parameters:
    system: mass_spring_damper
    mode: lockstep
    params:
      mass: 2.0
      spring: 1.5
      damping: 0.2
