# Does CoTO-PPO's policy learn past its TO when every step's proposal is a PPO sample?
# (results/beyond-the-paper.md, section 7). Under the look-ahead the policy wins 5-9 % of its training steps: PPO
# sees ~110 samples per 2048-step rollout and behavioural cloning ~1480 pairs, and the policy alone plateaus at its
# TO's level (18.71 m at 150k, TO 18.97). With ppo_samples 'all' the TO-won steps' proposals, simulated anyway, are
# trained too, with the one-step counterfactual advantage r_RL - r_TO + gamma (V(s'_RL) - V(s'_TO)), 2048 samples
# per rollout like pure PPO. Mixed winners and losers: advantages are centred again (a constant offset is then a
# baseline, and an all-negative one would spread the policy). The reference is progress-la-cfbc
# (lookahead-confirm.yaml), the same run with ppo_samples 'winners' and no centring.
# Run: coto study studies/all-samples.yaml
name: all-samples
out: runs/all-samples
algo: coto-ppo
steps: 300000
budget: 100000
snapshot_every: 50000
seeds: [0, 1]
evaluation: {trials: 30, deterministic: true}
references:
  ppo: [results/seeds/ppo-s1, results/seeds/ppo-s2]
  to: true
variants:
  progress-la-all:
    planner_preset: progress
    arbitration: lookahead
    ppo: {advantage_baseline: to, ppo_samples: all, minibatch_size: 64, advantage_centering: true,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
