# Three hosts: the target simulator (a robot's stand-in) and the alignment node elsewhere, two source-simulator workers here.
# On this host: `maxdt run multi_host` (prints the command line of each external node); on the other hosts run those
# commands (same ROS_DOMAIN_ID, the printed params files copied over). See docs/multi_host.md.
name: multi_host
description: tiny budgets of sm_to_sm; target simulator and alignment on other hosts; static peers + multicast
scenario: sm_to_sm
quick: true
overrides:
  source_policy: {pg: {iterations: 3, rollouts: 10}}
  transfer: {n_source: 6, n_target: 4, m: 4, init_repeats: 1, init: {iterations: 2}, improve: {iterations: 4, rollouts: 6, accept: 2}}
  evaluation: {starts: 8}
seed: 0
baseline: false
# Discovery: SUBNET = multicast on the local network (hosts on one subnet find each other). `hosts` adds unicast
# static peers (ROS_STATIC_PEERS) for hosts multicast does not reach; with discovery_range LOCALHOST they are the
# only way out. Replace the addresses with your hosts'.
discovery_range: SUBNET
hosts: [robot-host, align-host]  # your hosts' names or addresses
restarts: 3                # a node killed by a signal is restarted (a learner resumes from its checkpoint)
timeouts: {startup: 120, step: 10, run: 600}
nodes:
  source_sim: {workers: 2}              # two local simulator processes: /source_sim/w0, /source_sim/w1
  target_sim: {external: true}          # ros2 run maxdt_ros simulator ... on the robot host
  alignment: {external: true}           # ros2 run maxdt_ros alignment ... on a third host
