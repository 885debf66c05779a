# Parameters for the containers of docker/compose.yaml (one file, keyed by node name).
sim:
  ros__parameters:
    real_time: true
arbiter:
  ros__parameters:
    mode: coto
    deterministic: true
    lock_step: false
learner:
  ros__parameters:
    policy_file: /coto/results/coto-ppo/policy.pt
