# The smallest useful study (tests/test_study.py runs it): CoTO-PPO against pure PPO and the TO, 2 seeds each,
# 768 steps in updates of 256, a snapshot every 512 (and of the untrained policy), 2 evaluation episodes.
# Run: coto study studies/smoke.yaml            (a few minutes on 2 cores; output in runs/study-smoke/report/)
name: smoke
out: runs/study-smoke
steps: 768
snapshot_every: 512
seeds: [0, 1]
evaluation: {trials: 2, deterministic: true}
references:
  ppo: ppo          # the variant below: pure PPO trained by the study itself
  to: true          # the TO alone with each variant's planner settings
variants:
  coto:
    algo: coto-ppo
    planner_preset: paper
    ppo: {n_steps: 256}
  ppo:
    algo: ppo
    ppo: {n_steps: 256}
