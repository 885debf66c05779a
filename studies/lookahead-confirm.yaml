# Does the look-ahead comparison make CoTO-PPO's policy learn faster, with the `progress` TO?
# (results/beyond-the-paper.md, section 6). The same learner (all learner options), one-step vs look-ahead,
# 2 seeds, 50k steps of a 300k-step schedule. Seed 0 of both variants comes from earlier studies
# (lookahead.yaml, screen.yaml): copied into runs/lookahead-confirm/, adopted and resumed.
# Run: coto study studies/lookahead-confirm.yaml
name: lookahead-confirm
out: runs/lookahead-confirm
algo: coto-ppo
steps: 300000
budget: 50000
snapshot_every: 50000
seeds: [0, 1]
evaluation: {trials: 30, deterministic: true}
references:
  ppo: [results/seeds/ppo-s1, results/seeds/ppo-s2]
  to: true
variants:
  progress-la-cfbc:
    planner_preset: progress
    arbitration: lookahead
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
  progress-cfbc:
    planner_preset: progress
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
