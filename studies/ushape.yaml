# After the 1M study and the spread screen (results/spread/): heads that can choose an end. The TO drives
# full speed forward or full speed back; a unimodal Beta head cloned to that either stays flat (its samples rarely
# beat the TO: the policy wins ~5 % of its training steps) or, made narrow, averages the two into a stop (the policy
# alone then stops). min_concentration 0.2 lets a head be U- or J-shaped, and the likelihood (bc_loss nll) fits it
# (docs/design.md, "CoTO-PPO's learner options"). The configuration of studies/coto-horizon.yaml otherwise.
# Screened on the 300k schedule, stopped at 150k (resumable to 300k), 2 seeds; compared with the horizon
# configuration's runs at the same steps (results/lookahead/progress-la-cfbc-s0, results/lookahead/confirm/:
# progress.csv; results/lookahead/policy-alone/ and results/horizon/snapshots/: evaluations at 51k and 151k).
# Run: coto study studies/ushape.yaml
name: ushape
out: results/ushape
algo: coto-ppo
steps: 300000
budget: 150000
snapshot_every: 50000
seeds: [0, 1]
evaluation: {trials: 30, deterministic: true}
references:
  to: true
variants:
  progress-la-cfbc-u02:
    planner_preset: progress
    arbitration: lookahead
    deploy_arbitration: horizon
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002, bc_loss: nll, min_concentration: 0.2}
