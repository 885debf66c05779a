# The beyond-the-paper configuration of CoTO-PPO (results/beyond-the-paper.md, section 10;
# results/coto-horizon/): the `progress` TO, trained with the look-ahead comparison and the learner options
# of section 4, deployed with the horizon comparison. 3 seeds x 300k steps, the policies evaluated on 100
# held-out episodes, deterministic. The shipped runs are results/lookahead/progress-la-cfbc-s0 and
# results/lookahead/confirm/progress-la-cfbc-s{1,2} (trained by lookahead-confirm.yaml and extended with
# `coto train --resume RUN --stop-at 300000`; the same trials as this study's).
# Run: coto study studies/coto-horizon.yaml   (a seed took 71 min of training on this 2-core machine; resumable)
name: coto-horizon
out: runs/coto-horizon
algo: coto-ppo
steps: 300000
snapshot_every: 50000
seeds: [0, 1, 2]
evaluation: {trials: 100, deterministic: true}
references:
  ppo: [results/seeds/ppo-s1, results/seeds/ppo-s2]
  to: true
variants:
  progress-la-cfbc:
    planner_preset: progress
    arbitration: lookahead
    deploy_arbitration: horizon
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
