# The coto graph for scripts/launch_graph.sh (see coto_arbiter/graph.py for every key).
graph:
  groups: 1
  lock_step: true
  episodes: 3
  first_seed: 1000000000        # evaluation seeds: no training run draws these (coto_sim.rollout)
  policy_file: results/coto-ppo/policy.pt
  train: false
  record: true
  record_dir: runs/graph

arbiter:
  ros__parameters:
    mode: coto
    deterministic: true
    planner_timeout_s: 0.05
    cold_plan_timeout_s: 0.6     # a cold first plan may take longer; in lock-step the graph waits, as in process
    learner_timeout_s: 0.05
    simulate_timeout_s: 0.1
