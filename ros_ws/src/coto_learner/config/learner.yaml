# Parameters of the `learner` node (ros2 run coto_learner learner --ros-args --params-file config/learner.yaml).
# The ppo.* block is also read by `coto train --config config/learner.yaml` (PPOConfig fields).
# Defaults: OpenAI Baselines PPO2 `mujoco` (design.md §3) plus behavioural cloning (paper eq. 3).
learner:
  ros__parameters:
    policy_file: ""            # policy file or checkpoint to serve; empty = fresh policy from `seed`
    training: false            # true: learn from `transition` (RL steps -> PPO, TO steps -> BC)
    out_dir: runs/learner      # training: checkpoint.pt + policy.pt after every update
    resume: true               # training: continue from out_dir/checkpoint.pt if it exists
    update_every: 2048         # transitions (RL + TO) between updates
    bc_capacity: 0             # 0: BC dataset cleared after every update
    snapshot_every: 0          # training: keep the policy every this many transitions in out_dir/snapshots/ (0: none)
    tensorboard: true          # training: TensorBoard events in out_dir/tb/ beside progress.csv
    seed: 0
    status_period_s: 1.0         # s
    obs_dim: 7                 # fresh policy only: CarFlagRun observation / action bounds
    action_low: [-3.0, -0.7]
    action_high: [3.0, 0.7]
    max_streams: 64            # training: arbiters whose per-stream state is kept (least recently heard evicted)
    transition_queue_depth: 10000  # training: transitions the middleware keeps waiting (oldest dropped beyond)
    service_queue_depth: 10    # act requests kept waiting while one is served (oldest dropped beyond)
    executor: single           # events | single | auto (launch_graph.sh lock-step graphs: events)
    ppo:
      n_steps: 2048
      gamma: 0.99
      gae_lambda: 0.95
      n_epochs: 10
      n_minibatches: 32
      learning_rate: 0.0003
      anneal_lr: true
      total_steps: 1000000
      adam_eps: 0.00001
      max_grad_norm: 0.5
      clip_range: 0.2
      clip_value: true
      ent_coef: 0.0
      vf_coef: 0.5
      normalize_advantage: true
      normalize_observation: true
      obs_clip: 10.0
      hidden_sizes: [64, 64]
      action_eps: 0.000001
      min_concentration: 1.0          # alpha, beta = softplus + this; below 1 a head may be U-shaped (fresh policies)
      bc_epochs: 10
      bc_minibatches: 32
      bc_learning_rate: 0.0003
      torch_threads: 1
      # CoTO-PPO learner options (docs/design.md, "CoTO-PPO's learner options"); each default is the paper's
      minibatch_size: 0               # > 0: PPO minibatches of this many samples (0: n_minibatches parts)
      advantage_centering: true       # false: advantages divided by their root mean square, not centred
      advantage_baseline: value       # to: against the TO's counterfactual outcome (in-process training)
      bc_min_gap_m: 0.0               # clone the TO only where it won by more than this [m]
      bc_decay: none                  # policy_share: BC learning rate times (1 - policy share)
      ppo_samples: winners            # all: every proposal (needs the counterfactual: in-process training)
      bc_loss: mode_mse               # nll: the TO action's negative log-likelihood (also narrows the spread)
      bc_pairs: to_wins               # every_step: the TO's action on every step (in-process training)
      bc_spread_weight: 0.0           # plus this times the policy's variance (mode_mse): samples near the TO
