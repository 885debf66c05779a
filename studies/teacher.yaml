# After results/spread/ and results/ushape/: a teacher that does not fade. Both sharper-head screens
# raised the training share 3-4x, and the policy alone collapsed, because cloning (the TO's wins only, faded with
# the share) lost its pairs and PPO on look-ahead wins took over. Here the TO's action is cloned on every step,
# the policy's wins too (bc_pairs every_step; no gap filter, no fading), beside PPO on the winners, with the
# u-shaped heads of results/ushape/ (min_concentration 0.2, likelihood cloning), whose proposals compete.
# Screened on the 300k schedule, stopped at 150k (resumable to 300k), 2 seeds; compared with the horizon
# configuration's runs at the same steps (results/lookahead/, results/horizon/snapshots/).
# Run: coto study studies/teacher.yaml
name: teacher
out: results/teacher
algo: coto-ppo
steps: 300000
budget: 150000
snapshot_every: 50000
seeds: [0, 1]
evaluation: {trials: 30, deterministic: true}
references:
  to: true
variants:
  progress-la-every-u02:
    planner_preset: progress
    arbitration: lookahead
    deploy_arbitration: horizon
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_pairs: every_step, bc_loss: nll, min_concentration: 0.2}
