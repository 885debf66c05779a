"""Typed configuration of the learner: OpenAI Baselines PPO2 ``mujoco`` defaults plus behavioural cloning.

Every default below is the Baselines value (``baselines/ppo2/defaults.py: mujoco()`` and ``ppo2.learn``) unless
the comment says otherwise. Built like every coto configuration by :func:`coto_config.loading.load_dataclass`
(a YAML file of these fields, the ``ppo`` block of a learner params file, ``key=value`` overrides).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from coto_config.loading import load_dataclass
from coto_config.options import option


#: advantage_baseline choices: V(s) (PPO, the paper) or the TO's counterfactual r_TO + gamma V(s'_TO).
ADVANTAGE_BASELINES = ('value', 'to')
#: bc_decay choices.
BC_DECAYS = ('none', 'policy_share')
#: ppo_samples choices: the policy-won steps only (D_PPO, the paper) or every step's policy proposal.
PPO_SAMPLES = ('winners', 'all')
#: bc_loss choices: the paper's MSE of the mode, or the negative log-likelihood of the TO's action.
BC_LOSSES = ('mode_mse', 'nll')
BC_PAIRS = ('to_wins', 'every_step')


@dataclass
class PPOConfig:
    # --- rollout / GAE ---------------------------------------------------------------------------------------
    # environment steps per update (all environments together)
    n_steps: int = option(
        2048,
        'environment steps per update in the in-process trainer (the node uses update_every)', low=1, high=10**8)
    gamma: float = option(0.99, 'discount factor', low=0.0, high=1.0)
    gae_lambda: float = option(0.95, 'GAE lambda', low=0.0, high=1.0)
    # --- optimisation ----------------------------------------------------------------------------------------
    n_epochs: int = option(10, 'PPO epochs per update', low=0, high=1000)
    n_minibatches: int = option(32, 'PPO minibatches per epoch', low=1, high=10**6)
    learning_rate: float = option(
        3e-4,
        'Adam learning rate of PPO (annealed linearly when anneal_lr)', low=1e-08, high=1.0)
    # lr * (1 - steps_done / total_steps), as Baselines' linear schedule
    anneal_lr: bool = option(True, 'anneal both learning rates linearly to 0 over total_steps')
    # horizon of the annealing schedule (the trainer sets it to --steps)
    total_steps: int = option(1_000_000, 'environment steps of the annealing schedule', low=1, high=10**12)
    adam_eps: float = option(1e-5, 'Adam epsilon', low=1e-12, high=1.0)
    max_grad_norm: float = option(0.5, 'global gradient-norm clip', low=1e-06, high=1e6)
    clip_range: float = option(0.2, 'PPO ratio clip (and value clip) range', low=0.0001, high=0.999)
    # Baselines clips the value prediction with the same range
    clip_value: bool = option(True, 'clip the value prediction like Baselines PPO2')
    ent_coef: float = option(0.0, 'entropy bonus coefficient', low=0.0, high=100.0)
    vf_coef: float = option(0.5, 'value loss coefficient', low=0.0, high=100.0)
    normalize_advantage: bool = option(True, 'normalise advantages per minibatch')  # per minibatch, as Baselines
    # --- CoTO-PPO learner options (each default is the paper-faithful / Baselines setting) ------------------
    # minibatch_size > 0: minibatches of that many samples (Baselines' defaults give 2048 / 32 = 64), however
    # many PPO samples the TO left; 0: n_minibatches equal parts of whatever the rollout holds.
    minibatch_size: int = option(
        0,
        'PPO minibatches of this many samples (0: n_minibatches equal parts)', low=0, high=10**8)
    # advantage_centering False: normalise advantages by their root mean square only (no mean subtracted),
    # so a minibatch of winners-only advantages keeps its sign.
    advantage_centering: bool = option(
        True,
        'subtract the mean when normalising advantages (false: root mean square only)')
    # advantage_baseline 'to': the advantage of a policy-won step is taken against the TO's counterfactual,
    # A = r_RL - r_TO + gamma * (V(s'_RL) - V(s'_TO)) + the GAE tail, which the shadow simulation provides;
    # 'value': against V(s), as plain PPO (the paper). See docs/design.md, "CoTO-PPO's learner options".
    advantage_baseline: str = option(
        'value',
        'baseline of a policy-won step: value (V(s), the paper) or to (the TO counterfactual)',
        choices=ADVANTAGE_BASELINES)
    # bc_min_gap_m > 0: clone the TO only on steps it won by more than this one-step reward [m]; 0: every
    # TO-won step (the paper), ties included.
    bc_min_gap_m: float = option(
        0.0,
        'clone the TO only on steps it won by more than this one-step reward (0: every one)', unit='m',
        low=0.0, high=1e6)
    # bc_decay 'policy_share': the BC learning rate is multiplied by (1 - the rollout's policy share), so BC
    # fades as the policy wins; 'none': constant (the paper).
    bc_decay: str = option(
        'none',
        'BC learning rate: none (constant) or policy_share (times 1 - the rollout policy share)', choices=BC_DECAYS)
    # ppo_samples 'all': every step's policy proposal is a PPO sample. A TO-won step's proposal was simulated
    # too (the shadow step), so it is trained with the one-step counterfactual advantage
    # A = r_RL - r_TO + gamma * (V(s'_RL) - V(s'_TO)), and the critic learns the executed step's TD target
    # r_TO + gamma * V(s'_TO) there. Needs advantage_baseline 'to'. 'winners': D_PPO = the policy-won steps
    # (the paper). See docs/design.md, "CoTO-PPO's learner options".
    ppo_samples: str = option(
        'winners',
        'PPO samples: winners (the policy-won steps, the paper) or all (every proposal; needs the TO '
        'counterfactual, which Transition messages do not carry)', choices=PPO_SAMPLES)
    # bc_loss 'nll': clone the TO by the negative log-likelihood of its action under the Beta policy (targets kept
    # 0.5 % inside the box, so the density stays bounded) instead of the MSE of the mode (the paper, eq. 3). The
    # mode MSE leaves the policy's spread to PPO, which sees few samples under CoTO: its entropy stays near 0 and
    # its samples lose; the likelihood also narrows the spread around the TO's action.
    bc_loss: str = option(
        'mode_mse',
        'behavioural cloning loss: mode_mse (the paper, eq. 3) or nll (log-likelihood of the TO '
        'action)', choices=BC_LOSSES)
    # bc_pairs 'every_step': clone the TO's action on every step whose TO candidate is known, the policy's wins
    # too, so that cloning keeps its data when the policy's samples compete (results/ushape/: with the TO's wins
    # only, BC pairs fell from ~1400 to ~100 per update and the policy alone collapsed). 'to_wins': the paper.
    # The graph's Transition messages carry no TO candidate on a policy-won step: there it routes as 'to_wins'.
    bc_pairs: str = option(
        'to_wins', "behavioural-cloning pairs: to_wins (the TO's wins, the paper) or every_step (the TO's action "
        "on every step, the policy's wins too; in-process training)", choices=BC_PAIRS)
    # bc_spread_weight w: the mode-MSE loss plus w times the policy's variance on the unit box (per dimension,
    # averaged like the MSE). At w = 1 it is about the squared error a sample would make, (mode - a_TO)^2 + Var:
    # cloning then places the policy's samples near the TO's action, not only its peak. The mode MSE alone lets
    # the Beta stay nearly flat around a correct mode, and flat samples rarely beat the TO (5-7 % of the training
    # steps), which starves PPO on D_PPO. mode_mse only (the likelihood narrows the spread by itself).
    bc_spread_weight: float = option(
        0.0, "weight of the policy's variance on the unit box in the mode-MSE BC loss (0: the paper)",
        low=0.0, high=1000.0)
    # --- observation normalisation (Baselines VecNormalize: eps 1e-8, clip 10) -----------------------------
    normalize_observation: bool = option(True, 'running mean/std observation normalisation (fresh policies only)')
    obs_clip: float = option(10.0, 'clip of normalised observations (fresh policies only)', low=0.001, high=1e6)
    # --- networks (Baselines mlp: 2 x 64 tanh, orthogonal init; value_network='copy' -> separate nets) -------
    hidden_sizes: tuple[int, ...] = option((64, 64), 'hidden layer widths of both MLPs (fresh policies only)')
    # Beta samples are clamped to [eps, 1 - eps] (not a Baselines setting)
    action_eps: float = option(
        1e-6,
        'Beta samples are clamped to [eps, 1 - eps] (fresh policies only)', low=1e-09, high=0.49)
    # min_concentration c: alpha, beta = softplus(x) + c. 1: unimodal heads (the usual Beta policy). Below 1 a
    # head can be U-shaped (mass at both ends: full speed forward or back, the TO's choice on 96 % of its steps)
    # instead of averaging the two into a stop; clone with bc_loss 'nll' to fit that shape (docs/design.md).
    min_concentration: float = option(
        1.0, 'alpha, beta = softplus(x) + this: 1 unimodal heads, below 1 also U/J-shaped ones (fresh policies '
        'only)', low=0.01, high=1.0)
    # --- behavioural cloning (paper eq. 3), on (state, TO action) pairs --------------------------------------
    bc_epochs: int = option(10, 'behavioural-cloning epochs per update', low=0, high=1000)
    bc_minibatches: int = option(32, 'behavioural-cloning minibatches per epoch', low=1, high=10**6)
    # own Adam on the actor parameters, annealed like learning_rate
    bc_learning_rate: float = option(
        3e-4,
        'Adam learning rate of behavioural cloning (actor only)', low=1e-08, high=1.0)
    # --- compute ---------------------------------------------------------------------------------------------
    # measured: the 2x64 nets do not gain from more threads (see README)
    torch_threads: int = option(1, 'torch intra-op threads', low=1, high=256)

    def __post_init__(self) -> None:
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        self.validate()

    def validate(self) -> None:
        def check(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(f'PPOConfig: {msg}')

        check(self.n_steps >= 1, f'n_steps must be >= 1, got {self.n_steps}')
        check(0.0 <= self.gamma <= 1.0, f'gamma must be in [0, 1], got {self.gamma}')
        check(0.0 <= self.gae_lambda <= 1.0, f'gae_lambda must be in [0, 1], got {self.gae_lambda}')
        check(self.n_epochs >= 0, f'n_epochs must be >= 0, got {self.n_epochs}')
        check(1 <= self.n_minibatches <= self.n_steps,
              f'n_minibatches must be in [1, n_steps={self.n_steps}], got {self.n_minibatches}')
        check(self.learning_rate > 0, f'learning_rate must be > 0, got {self.learning_rate}')
        check(self.total_steps >= 1, f'total_steps must be >= 1, got {self.total_steps}')
        check(self.adam_eps > 0, f'adam_eps must be > 0, got {self.adam_eps}')
        check(self.max_grad_norm > 0, f'max_grad_norm must be > 0, got {self.max_grad_norm}')
        check(0 < self.clip_range < 1, f'clip_range must be in (0, 1), got {self.clip_range}')
        check(self.ent_coef >= 0, f'ent_coef must be >= 0, got {self.ent_coef}')
        check(self.vf_coef >= 0, f'vf_coef must be >= 0, got {self.vf_coef}')
        check(self.obs_clip > 0, f'obs_clip must be > 0, got {self.obs_clip}')
        check(len(self.hidden_sizes) >= 1 and all(h >= 1 for h in self.hidden_sizes),
              f'hidden_sizes must be positive layer widths, got {self.hidden_sizes}')
        check(0 < self.action_eps < 0.5, f'action_eps must be in (0, 0.5), got {self.action_eps}')
        check(0 < self.min_concentration <= 1, f'min_concentration must be in (0, 1], got {self.min_concentration}')
        check(self.minibatch_size >= 0, f'minibatch_size must be >= 0 (0: n_minibatches parts), got {self.minibatch_size}')
        check(self.advantage_baseline in ADVANTAGE_BASELINES,
              f'advantage_baseline must be one of {ADVANTAGE_BASELINES}, got {self.advantage_baseline!r}')
        check(self.bc_min_gap_m >= 0, f'bc_min_gap_m must be >= 0 [m], got {self.bc_min_gap_m}')
        check(self.bc_decay in BC_DECAYS, f'bc_decay must be one of {BC_DECAYS}, got {self.bc_decay!r}')
        check(self.bc_loss in BC_LOSSES, f'bc_loss must be one of {BC_LOSSES}, got {self.bc_loss!r}')
        check(self.bc_pairs in BC_PAIRS, f'bc_pairs must be one of {BC_PAIRS}, got {self.bc_pairs!r}')
        check(self.bc_pairs == 'to_wins' or self.bc_min_gap_m == 0,
              "bc_pairs 'every_step' clones the TO whoever won: bc_min_gap_m (which TO wins to clone) must be 0")
        check(self.bc_spread_weight >= 0, f'bc_spread_weight must be >= 0, got {self.bc_spread_weight}')
        check(self.bc_spread_weight == 0 or self.bc_loss == 'mode_mse',
              "bc_spread_weight needs bc_loss 'mode_mse' (the likelihood already narrows the spread)")
        check(self.ppo_samples in PPO_SAMPLES,
              f'ppo_samples must be one of {PPO_SAMPLES}, got {self.ppo_samples!r}')
        check(self.ppo_samples == 'winners' or self.advantage_baseline == 'to',
              "ppo_samples 'all' needs advantage_baseline 'to' (a lost proposal's advantage is taken against "
              "the TO's outcome)")
        check(self.bc_epochs >= 0, f'bc_epochs must be >= 0, got {self.bc_epochs}')
        check(self.bc_minibatches >= 1, f'bc_minibatches must be >= 1, got {self.bc_minibatches}')
        check(self.bc_learning_rate > 0, f'bc_learning_rate must be > 0, got {self.bc_learning_rate}')
        check(self.torch_threads >= 1, f'torch_threads must be >= 1, got {self.torch_threads}')

    # --- (de)serialisation -----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d['hidden_sizes'] = list(self.hidden_sizes)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base: 'PPOConfig | None' = None) -> 'PPOConfig':
        """A config from ``base`` (defaults if None) with the keys of ``data`` replaced, type-checked
        (:func:`coto_config.loading.load_dataclass`)."""
        return load_dataclass(cls, data, base=base)

    def replace(self, **changes: Any) -> 'PPOConfig':
        return PPOConfig.from_dict(changes, base=self)


__all__ = ['PPOConfig']
