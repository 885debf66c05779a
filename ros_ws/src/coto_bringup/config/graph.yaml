# The main job (`make demo`, scripts/launch_graph.sh without a config): the controller that is best on the test
# set (results/test-set/README.md) - pure PPO's 1M policy and the `progress` TO under the horizon comparison,
# each candidate continued in an exact world of its own (the continuation node) - in lock-step on three
# development episodes. Every key: coto_bringup/graph.py. The paper's configuration: graph-paper.yaml.
graph:
  groups: 1
  lock_step: true
  episodes: 3
  first_seed: 1000000000        # development episodes (coto_sim.rollout.EPISODE_SETS): no training run draws these
  policy_file: results/ppo/policy.pt
  planner_preset: progress      # coto_planner/presets/progress.yaml, for the planner and the continuation node
  train: false
  record: true
  record_dir: runs/graph

arbiter:
  ros__parameters:
    mode: coto
    comparison: horizon
    deterministic: true
    planner_timeout_s: 0.05
    cold_plan_timeout_s: 0.6     # a cold first plan may take longer; in lock-step the graph waits, as in process
    learner_timeout_s: 0.05
    simulate_timeout_s: 0.1
    comparison_timeout_s: 1.0    # lock-step: both continuations (about 60 ms of CPU here); the graph waits for them
