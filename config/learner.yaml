# Learner nodes for the sm_to_sm scenario, one section per role (run each with its namespace):
#   ros2 run maxdt_ros learner --ros-args --params-file <this> -r __ns:=/source     (role source)
#   ros2 run maxdt_ros learner --ros-args --params-file <this> -r __ns:=/target     (role target)
#   ros2 run maxdt_ros learner --ros-args --params-file <this> -r __ns:=/baseline   (role baseline)
# with simulators in /source_sim (simulator_mass_spring_damper.yaml), /target_sim and /baseline_sim
# (simulator_sm_to_sm_target.yaml) and the alignment node in /alignment (alignment.yaml, whose
# n_source/n_target match quick: true). Results: maxdt_results/<role>-<time>-<pid>.json under the
# directory each learner was started in ({role}, {time}, {pid} are replaced: a file per run).
/source/learner:
  ros__parameters:
    role: source
    scenario: sm_to_sm
    quick: true
    seed: 0
    simulator: /source_sim
    linger: true         # keep pi*_S (latched) available for the target learner
/target/learner:
  ros__parameters:
    role: target
    scenario: sm_to_sm
    quick: true
    seed: 0
    simulator: /target_sim
    source_simulator: /source_sim
    mapping_topic: /alignment/chi_s
    source_policy_topic: /source/policy
    results_file: "maxdt_results/{role}-{time}-{pid}.json"
/baseline/learner:
  ros__parameters:
    role: baseline
    scenario: sm_to_sm
    quick: true
    seed: 0
    simulator: /baseline_sim
    results_file: "maxdt_results/{role}-{time}-{pid}.json"
