# Does cloning the TO by likelihood (bc_loss: nll) let CoTO-PPO's stochastic policy win more of its training
# steps, and so learn more by PPO? (results/beyond-the-paper.md, section 8). Under the look-ahead the
# policy wins 5-7 % of its training steps and its entropy rises to ~0 nats (results/lookahead/progress-la-cfbc-s0,
# learning_curve.png): the mode MSE of the paper's BC places the mode, PPO would have to narrow the spread, and it
# sees ~110 samples per rollout. The likelihood narrows it around the TO's action. Screening: seed 0, 50k steps of
# the 300k-step schedule, against progress-la-cfbc-s0 (lookahead-confirm.yaml), the same run with the mode MSE.
# Run: coto study studies/bc-nll.yaml
name: bc-nll
out: runs/bc-nll
algo: coto-ppo
steps: 300000
budget: 50000
snapshot_every: 50000
seeds: [0]
evaluation: {trials: 30, deterministic: true}
references:
  to: true
variants:
  progress-la-cfbc-nll:
    planner_preset: progress
    arbitration: lookahead
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002, bc_loss: nll}
