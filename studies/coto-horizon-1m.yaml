# The beyond-the-paper configuration (studies/coto-horizon.yaml: the `progress` TO,
# trained with the look-ahead comparison and the learner options of results/beyond-the-paper.md section 4,
# deployed with the horizon comparison) taken to 1M steps, 3 seeds, the learning rate annealed over 1M.
# Compared with pure PPO at 1M (results/ppo, one seed: 19.22 m on 100 episodes) and the `progress` TO alone.
# Run: coto study studies/coto-horizon-1m.yaml      (~4 h of training per seed on a 2-core machine, two trials
# at a time; stop it anywhere and run it again: every trial resumes from its checkpoint). Evaluating a horizon
# policy costs ~22 s per episode: 4 points x 3 seeds x 50 episodes is about 3.7 h more.
# The trials live in results/ (not runs/): their checkpoints are committed as they advance, so the study resumes
# from them on any checkout.
name: coto-horizon-1m
out: results/coto-horizon-1m
algo: coto-ppo
steps: 1000000
snapshot_every: 250000
seeds: [0, 1, 2]
evaluation: {trials: 50, deterministic: true}
references:
  to: true
variants:
  progress-la-cfbc:
    planner_preset: progress
    arbitration: lookahead
    deploy_arbitration: horizon
    ppo: {advantage_baseline: to, minibatch_size: 64, advantage_centering: false,
          bc_decay: policy_share, bc_min_gap_m: 0.002}
