# Alignment node: `ros2 run maxdt_ros alignment --ros-args --params-file <this> -r __ns:=/alignment`.
# n_source / n_target match config/learner.yaml (sm_to_sm with quick: true publishes 8 source and
# 4 target traces, once): the node aligns when it holds that many and, until then, says every 10 s
# what it waits for. For full budgets (quick: false) set them to the scenario's 20 and 10. aligner
# is the scenario's (transfer.aligner), so the graph learns the scenario's chi_S; the other values are
# TransferConfig's defaults (maxdt_ros/core/transfer.py).
/**/alignment:
  ros__parameters:
    source_topic: /source/trajectories
    target_topic: /target/trajectories
    output_topic: /alignment/chi_s   # latched (reliable, transient local, depth 1)
    n_source: 8          # = sm_to_sm quick transfer.n_source
    n_target: 4          # = sm_to_sm quick transfer.n_target
    k: 4
    mu: 1.0
    d: 0                 # 0: min(m_S, m_T)
    graph: heat          # heat | geometry
    top_q: 0             # 0: the dense W of Eq. 4
    scale: 1.0
    constraint: joint    # joint | within
    center: false
    stride: 1
    aligner: dynamics    # = sm_to_sm's transfer.aligner (also the node's default: core.align.DEFAULT_ALIGNER)
    aligner_params: ""   # sm_to_sm's aligner takes its defaults
