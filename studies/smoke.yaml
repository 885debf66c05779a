# The smallest useful study (tests/test_study.py runs it): CoTO-PPO against pure PPO and the TO, 2 seeds each,
# 512 steps in updates of 128. Snapshots every 384 steps (and of the untrained policy): 384 does not divide 512,
# so the final policy is a table point of its own (0, 384, 512). 2 evaluation episodes per policy.
# Run: coto study studies/smoke.yaml            (a few minutes on 2 cores; output in runs/study-smoke/report/)
name: smoke
out: runs/study-smoke
steps: 512
snapshot_every: 384
seeds: [0, 1]
evaluation: {trials: 2, deterministic: true}
references:
  ppo: ppo          # the variant below: pure PPO trained by the study itself
  to: true          # the TO alone with each variant's planner settings
variants:
  coto:
    algo: coto-ppo
    planner_preset: paper
    ppo: {n_steps: 128}
  ppo:
    algo: ppo
    ppo: {n_steps: 128}
