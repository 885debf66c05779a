# The paper's configuration (Table 1 and its checks): the shipped CoTO-PPO policy (1M steps, results/coto-ppo),
# the paper's TO (terminal cost only) and Algorithm 1's one-step comparison, in lock-step on three development
# episodes:   scripts/demo.sh --paper   (= scripts/demo.sh --config ros_ws/src/coto_bringup/config/graph-paper.yaml)
graph:
  groups: 1
  lock_step: true
  episodes: 3
  first_seed: 1000000000        # development episodes (coto_sim.rollout.EPISODE_SETS)
  policy_file: results/coto-ppo/policy.pt
  planner_preset: paper
  train: false
  record: true
  record_dir: runs/graph-paper

arbiter:
  ros__parameters:
    mode: coto
    comparison: one-step
    deterministic: true
    planner_timeout_s: 0.05
    cold_plan_timeout_s: 0.6     # a cold first plan may take longer; in lock-step the graph waits, as in process
    learner_timeout_s: 0.05
    simulate_timeout_s: 0.1
