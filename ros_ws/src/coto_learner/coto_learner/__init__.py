"""coto_learner: PPO with Beta actions and behavioural cloning (torch core, no rclpy) and the learner node.

Public API::

    from coto_learner.config import PPOConfig                     # Baselines PPO2 mujoco defaults + BC
    from coto_learner.policy import BetaPolicy, PolicyServer, ActResult, RunningMeanStd
    from coto_learner.buffer import RolloutBuffer, BCDataset, compute_gae
    from coto_learner.algorithm import PPOAlgorithm               # update_ppo, update_bc, update
    from coto_learner.checkpoint import Checkpointer, CheckpointError, load_policy, save_policy_file
    from coto_learner.training_log import TrainingLogger, plot_learning_curve
    from coto_learner.train_ppo import train, EnvRunner, EpisodeTracker
    from coto_learner.controller import PolicyController, make_policy_controller
    from coto_learner.cli import add_train_arguments, run_train

Only ``learner_node`` imports rclpy. Importing the package puts MKL in its portable branch
(``coto_learner.numerics``): a policy acts to the same bits on every x86-64 CPU (training does not: torch's own
vector kernels still differ between CPUs, see that module).
"""

__version__ = '0.1.0'

# Before any module of this package imports torch: MKL's portable branch, the same numbers on every x86-64 CPU
# (see coto_learner.numerics).
from .numerics import request_portable_branch as _request_portable_branch  # noqa: E402

_request_portable_branch()
