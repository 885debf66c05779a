# After the 1M study (results/coto-horizon-1m/): does cloning with the policy's spread (bc_spread_weight, docs/design.md
# "CoTO-PPO's learner options") feed PPO more winning proposals than the horizon configuration's learner, and does
# that buy return? The configuration of studies/coto-horizon.yaml plus bc_spread_weight 1: the mode MSE plus the
# policy's variance, so that the stochastic proposals gather around the cloned action. Screened on the 300k
# schedule, stopped at 150k (resumable to 300k), 2 seeds: compared with the horizon configuration's own runs at
# the same steps (results/lookahead/progress-la-cfbc-s0, results/lookahead/confirm/progress-la-cfbc-s1: training
# share and return in progress.csv; results/horizon/snapshots: the horizon evaluation at 51k and 151k).
# Run: coto study studies/spread.yaml   (about 1 h per seed on one core of a 2-core machine, then 30-episode
# horizon evaluations of ~8 min per point)
name: spread
out: results/spread
algo: coto-ppo
steps: 300000
budget: 150000
snapshot_every: 50000
seeds: [0, 1]
evaluation: {trials: 30, deterministic: true}
references:
  to: true
variants:
  progress-la-cfbc-spread1:
    planner_preset: progress
    arbitration: lookahead
    deploy_arbitration: horizon
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002, bc_spread_weight: 1.0}
