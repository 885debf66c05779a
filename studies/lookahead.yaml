# Screening study of the look-ahead arbitration (results/beyond-the-paper.md): the one-step comparison
# vetoes any manoeuvre that pays later, so "never worse than the TO" fails at step 0 for every preset; comparing
# reward + the TO's predicted progress from each candidate's end state does not (30 episodes, untrained policy:
# 18.95 vs the TO's 18.97 with `progress`). Does CoTO-PPO still learn past its TO under it, and does its policy
# share rise? One seed first, 50k steps of a 300k-step schedule (then extended), with the learner options of screen.yaml.
# Run: coto study studies/lookahead.yaml
name: lookahead
out: runs/lookahead
algo: coto-ppo
steps: 300000          # the learning-rate schedule's length
budget: 50000          # stop here (resumable, extendable to `steps` later)
snapshot_every: 50000
seeds: [0]
evaluation: {trials: 30, deterministic: true}
references:
  to: true             # the TO alone with each variant's planner settings
variants:
  progress-la-cfbc:
    planner_preset: progress
    arbitration: lookahead
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
  paper-la-cfbc:
    planner_preset: paper
    arbitration: lookahead
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
  progress-la-paperlearner:
    planner_preset: progress
    arbitration: lookahead
