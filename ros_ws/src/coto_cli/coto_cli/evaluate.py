"""`coto evaluate`: a controller on evaluation episodes (the paper's Table 1 rows, one at a time).

  coto evaluate --mode to --trials 100
  coto evaluate --mode policy --policy results/ppo/policy.pt --trials 100 [--deterministic]
  coto evaluate --mode coto --policy POLICY [--deterministic] [--comparison lookahead|horizon]
  coto evaluate --mode coto --policy POLICY --episode-set test      # claims: the test set, nothing tuned there

The flags are derived from the configurations they set (``ArbitrationConfig``, ``EvaluationEpisodes``,
``PlannerConfig``): this module turns them into one :class:`coto_arbiter.evaluation.EvaluationConfig` at the top and
hands it down. Per-episode rows go to a CSV; the last line printed is one JSON object with the summary, which
names the episode set and its seeds.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, Mapping, Union

from coto_bag.command_line import print_json_result
from coto_config.options import add_arguments as add_config_arguments

#: ArbitrationConfig field -> (flags, metavar): the mode's flag (required) and the comparison's settings.
MODE_FLAG = {'mode': ('--mode', None)}
ARBITRATION_FLAGS = {'comparison': (('--comparison', '--arbitration'), None), 'rl_margin': ('--rl-margin', 'METRES'),
                     'horizon_replan_steps': ('--horizon-replan-steps', 'STEPS')}
#: EvaluationEpisodes field -> (flag, metavar).
EPISODE_FLAGS = {'episode_set': ('--episode-set', None), 'trials': ('--trials', 'N'),
                 'first_trial': ('--first-trial', 'INDEX')}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_planner.evaluation import add_planner_arguments
    from coto_sim.rollout import EvaluationEpisodes

    add_config_arguments(parser, ArbitrationConfig, MODE_FLAG, required=('mode',))
    parser.add_argument('--policy', type=Path, help='policy or checkpoint file (modes policy and coto)')
    parser.add_argument('--deterministic', action='store_true',
                        help="use the Beta distribution's mode instead of sampling (the TO is always deterministic)")
    add_config_arguments(parser, EvaluationEpisodes, EPISODE_FLAGS, defaults=True)
    parser.add_argument('--env-config', type=Path, help='YAML file overriding CarFlagRunConfig fields')
    parser.add_argument('--out', type=Path, help='directory for the per-episode CSV (default: runs/evaluate/...)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    add_arbitration_arguments(parser.add_argument_group('arbitration (mode coto)'))
    add_planner_arguments(parser.add_argument_group('trajectory optimizer (modes to and coto)'))


def add_arbitration_arguments(parser) -> None:
    """``--comparison``, ``--rl-margin``, ``--horizon-replan-steps``: the ArbitrationConfig fields beyond the mode."""
    from coto_arbiter.arbitration_config import ArbitrationConfig

    add_config_arguments(parser, ArbitrationConfig, ARBITRATION_FLAGS)


def arbitration_from_arguments(args: Union[argparse.Namespace, Mapping[str, Any]], mode: str = 'coto'):
    """The ArbitrationConfig the flags describe (``mode`` where the command has no ``--mode``)."""
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_config.options import changes_from_arguments

    values = vars(args) if isinstance(args, argparse.Namespace) else dict(args)
    changes = changes_from_arguments(values, ('mode', *ARBITRATION_FLAGS))
    return ArbitrationConfig(**{'mode': mode, **changes})


def config_from_arguments(args: argparse.Namespace):
    """The one EvaluationConfig ``coto evaluate``'s flags describe; ValueError in the flags' words."""
    from coto_arbiter.evaluation import EvaluationConfig
    from coto_config.loading import load_dataclass
    from coto_config.options import changes_from_arguments
    from coto_planner.evaluation import planner_config_from_args
    from coto_sim.car_flag_run import CarFlagRunConfig
    from coto_sim.rollout import EvaluationEpisodes

    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_config.options import check_arguments

    check_arguments(args, ArbitrationConfig, ARBITRATION_FLAGS)      # --rl-margin must be in [-0.01, 1.0], ...
    check_arguments(args, EvaluationEpisodes, EPISODE_FLAGS)         # --trials must be >= 1, ...
    arbitration = arbitration_from_arguments(args, mode=args.mode)
    if not arbitration.arbitrates:
        given = [flag for name, (flags, _) in ARBITRATION_FLAGS.items()
                 for flag in [flags[0] if isinstance(flags, tuple) else flags]
                 if getattr(args, name, None) is not None]
        if given:
            raise ValueError(f'{", ".join(given)} apply to --mode coto only')
    if arbitration.arbiter_mode.needs_policy and args.policy is None:
        raise ValueError(f'--mode {args.mode} needs --policy FILE')
    if not arbitration.arbiter_mode.needs_policy and args.policy is not None:
        raise ValueError(f'--mode {args.mode} runs no policy: drop --policy {args.policy} (it would be recorded but '
                         f'never used)')
    episodes = EvaluationEpisodes(**changes_from_arguments(args, EPISODE_FLAGS))
    env = load_dataclass(CarFlagRunConfig, args.env_config) if args.env_config else CarFlagRunConfig()
    planner = planner_config_from_args(args, in_process=True)
    return EvaluationConfig(arbitration, episodes, str(args.policy) if args.policy else None,
                            bool(args.deterministic), planner, env)


def evaluate_from_arguments(args: argparse.Namespace) -> dict:
    """Run the evaluation the flags describe; its summary (ValueError or OSError for what cannot be used)."""
    from coto_arbiter.evaluation import evaluate

    config = config_from_arguments(args)
    label = f"{config.arbitration.mode}{'-det' if config.is_deterministic else ''}-{config.episodes.episode_set}"
    out_dir = args.out or Path('runs') / 'evaluate' / f"{label}-{time.strftime('%Y%m%d-%H%M%S')}"
    return evaluate(config, out_dir, progress=not args.no_progress)


def run(args: argparse.Namespace) -> int:
    """Print the summary as one JSON object: 0; 2 with one line on stderr for flags or files that cannot be used."""
    return print_json_result('coto evaluate', lambda: evaluate_from_arguments(args))
