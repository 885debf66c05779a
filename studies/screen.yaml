# Screening study of CoTO-PPO's learner options and planner presets (results/beyond-the-paper.md, section 4): one
# seed first, 150k steps of a 300k-step schedule, a snapshot every 50k. Run: coto study studies/screen.yaml
name: screen
out: runs/screen
algo: coto-ppo
steps: 300000          # the learning-rate schedule's length
budget: 150000         # stop here (resumable, extendable to `steps` later)
snapshot_every: 50000
seeds: [0, 1]
evaluation: {trials: 30, deterministic: [true, false]}
references:
  ppo: [results/seeds/ppo-s1, results/seeds/ppo-s2]   # pure PPO runs to compare with (same snapshots)
  to: true                                           # the TO alone with each variant's planner settings
variants:
  pinned-paperlearner:
    planner_preset: progress-pinned
  pinned-cf:
    planner_preset: progress-pinned
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false}
  pinned-cfbc:
    planner_preset: progress-pinned
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
  progress-cfbc:
    planner_preset: progress
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
  paper-cfbc:
    planner_preset: paper
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
