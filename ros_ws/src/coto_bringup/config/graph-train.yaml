# CoTO-PPO trained online in the graph: K lock-step groups (sim + planner + arbiter) feed one learner.
#   scripts/launch_graph.sh ros_ws/src/coto_bringup/config/graph-train.yaml [--groups K] [--episodes N]
# The settings of `coto train --algo coto-ppo --steps 100000 --num-envs 2 --seed 0` (the paper's TO, one-step
# arbitration, PPOConfig's defaults): 2 groups x 251 episodes x 200 steps = 100,400 transitions, 49 updates of
# 2048, as the in-process run's 100,352 steps. Each update writes out_dir/progress.csv (the in-process trainer's
# columns), checkpoint.pt and policy.pt; a learner started again continues from the checkpoint.
# results/graph-training/README.md compares such runs with the in-process trainer.
graph:
  groups: 2
  lock_step: true
  episodes: 251                 # per group; the graph stops when every arbiter has run them
  first_seed: 0                 # training seeds (below 1e9); group g's episode i uses first_seed + 100000 g + i
  policy_file: ''               # a fresh policy from the learner's seed
  train: true
  record: true
  record_dir: runs/graph-train

learner:
  ros__parameters:
    out_dir: runs/graph-train/learner
    seed: 0
    snapshot_every: 50000       # transitions, as coto train --snapshot-every
    ppo:
      total_steps: 100000       # the learning-rate schedule's length (coto train sets it to --steps)

recorder:
  ros__parameters:
    # What a training run is checked and plotted from (coto training-audit, coto report) is all recorded; the
    # topics made for watching (the arbiter's markers, /tf, the planned paths) are not: over 500 episodes they
    # would be half the log and a share of the graph's CPU (bench/graph_training.py). Remove this to keep them.
    exclude_regex: '.*/(markers|tf|planned_path)'

arbiter:
  ros__parameters:
    mode: coto
    deterministic: false        # training: the policy's candidate is a sample, as in the in-process trainer
    # Lock-step never needs a deadline to keep time: generous ones, so that a step slowed by an update (both
    # run on the same cores) is never cut short to the TO alone.
    planner_timeout_s: 0.2
    learner_timeout_s: 0.2
    simulate_timeout_s: 0.2
