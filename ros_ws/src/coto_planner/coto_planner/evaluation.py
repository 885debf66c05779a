"""Command-line hooks of the planner: options for any argparse parser, and the TO-only controller.

Used by ``coto evaluate --mode to`` (package coto_cli) and by ``coto train`` / the CoTO arbiter::

    parser = argparse.ArgumentParser()
    add_planner_arguments(parser)                 # --planner-config, --planner-solver, ...
    args = parser.parse_args()
    controller = make_to_controller(args)         # a coto_sim.rollout.Controller
    results = run_episodes(env, controller, evaluation_seeds(100))

Precedence: PlannerConfig defaults < ``--planner-preset`` < ``--planner-config`` YAML < individual
``--planner-*`` options. Presets are named YAML files of PlannerConfig fields in ``coto_planner/presets/``
(:func:`preset_names`, :func:`load_preset`).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any, Mapping, Union

from coto_config.options import add_arguments, changes_from_arguments

from coto_planner.config import PlannerConfig
from coto_planner.to_controller import TOController

#: PlannerConfig fields with a command-line option of their own: field -> (flag, metavar); type, help (with
#: unit, range or choices) and validation come from the field's metadata. The rest are reachable through
#: --planner-config YAML.
_FLAGS = {
    'solver': ('--planner-solver', None),
    'horizon_steps': ('--planner-horizon', 'N'),
    'step_s': ('--planner-dt', 'SECONDS'),
    'time_budget_s': ('--planner-time-budget', 'SECONDS'),
    'weight_x': ('--planner-alpha', 'WEIGHT'),
    'weight_y': ('--planner-beta', 'WEIGHT'),
    'weight_heading': ('--planner-gamma', 'WEIGHT'),
    'max_steering_rate_radps': ('--planner-max-steering-rate', 'RAD_PER_S'),
    'max_acceleration_mps2': ('--planner-max-acceleration', 'M_PER_S2'),
    'stage_distance_weight': ('--planner-stage-distance-weight', 'WEIGHT'),
    'steering_command': ('--planner-steering-command', None),
}
#: Where argparse keeps a planner option: ``planner_<field>``.
_DEST_PREFIX = 'planner_'


#: In process nothing waits on the planner, so its solves get no wall-clock deadline (the largest budget
#: PlannerConfig allows; iteration limits still bound them): a deadline would make results depend on how
#: loaded the machine is, not only on the seed. The ROS planner node keeps its real-time budget.
IN_PROCESS_TIME_BUDGET_S = 10.0


def in_process_planner_config(config: PlannerConfig | None = None) -> PlannerConfig:
    """``config`` (default: PlannerConfig's defaults) for in-process training and evaluation: no deadline."""
    return (config or PlannerConfig()).replace(time_budget_s=IN_PROCESS_TIME_BUDGET_S)


PRESET_DIR = Path(__file__).resolve().parent / 'presets'
#: The preset the paper's results (Table 1) are made with: PlannerConfig's defaults.
PAPER_PRESET = 'paper'


def preset_names() -> list[str]:
    """The named planner presets shipped with coto (``coto_planner/presets/<name>.yaml``)."""
    return sorted(p.stem for p in PRESET_DIR.glob('*.yaml'))


def load_preset(name: str) -> dict[str, Any]:
    """The PlannerConfig fields of preset ``name`` (validated); ValueError naming the known ones otherwise."""
    import yaml

    names = preset_names()
    if name not in names:
        raise ValueError(f'unknown planner preset {name!r}; known: {", ".join(names)}')
    values = yaml.safe_load((PRESET_DIR / f'{name}.yaml').read_text()) or {}
    PlannerConfig.from_dict(values)  # a preset that does not validate is a bug, reported by name
    return dict(values)


def _dest(field_name: str) -> str:
    return f'{_DEST_PREFIX}{field_name}'


def add_planner_arguments(parser: Union[argparse.ArgumentParser, Any]) -> None:
    """Add the planner options to ``parser`` (an ArgumentParser or an argument group)."""
    parser.add_argument('--planner-preset', dest='planner_preset', choices=preset_names(), default=None,
                        help=f'named trajectory optimizer settings (coto_planner/presets/NAME.yaml; '
                             f'default: {PAPER_PRESET}, the paper\'s); --planner-config and --planner-* '
                             f'options override single fields of it')
    parser.add_argument('--planner-config', dest='planner_config', type=Path, metavar='YAML',
                        help='trajectory optimizer settings (PlannerConfig fields, flat or ROS '
                             'ros__parameters layout, e.g. coto_planner/config/planner.yaml)')
    add_arguments(parser, PlannerConfig, _FLAGS, dest_prefix=_DEST_PREFIX)
    parser.add_argument('--planner-cold-start-only', dest=_dest('cold_only'), action='store_true',
                        help='start every solve cold (no warm start), to measure what warm-starting buys')


def planner_config_from_args(args: Union[argparse.Namespace, Mapping[str, Any], None],
                             in_process: bool = False) -> PlannerConfig:
    """The PlannerConfig the flags of :func:`add_planner_arguments` describe (a command's top builds it once and
    hands it down). ``in_process``: for a command that trains or evaluates in process, without a wall-clock
    deadline (:func:`in_process_planner_config`) unless ``--planner-time-budget`` or ``--planner-config`` sets one.

    Raises ``ValueError`` with a user-facing message for a bad file or value.
    """
    if args is None:
        return in_process_planner_config() if in_process else PlannerConfig()
    values = vars(args) if isinstance(args, argparse.Namespace) else dict(args)
    config = _flags_config(values)
    budget_given = values.get(_dest('time_budget_s')) is not None or values.get('planner_config') is not None
    return in_process_planner_config(config) if in_process and not budget_given else config


def _flags_config(values: Mapping[str, Any]) -> PlannerConfig:
    path = values.get('planner_config')
    preset = values.get('planner_preset')
    base = PlannerConfig.from_dict(load_preset(preset)) if preset else PlannerConfig()
    try:
        config = PlannerConfig.from_yaml(path, base=base) if path else base
    except OSError as error:
        raise ValueError(f'cannot read planner config {path}: {error}') from error
    changes = changes_from_arguments(values, _FLAGS, dest_prefix=_DEST_PREFIX)
    if values.get(_dest('cold_only')):
        changes['warm_start'] = False
    return dataclasses.replace(config, **changes) if changes else config


def planner_flags_given(args: Union[argparse.Namespace, Mapping[str, Any]]) -> list[str]:
    """The planner options (as typed on the command line) that ``args`` sets, e.g. to refuse them on a resume."""
    values = vars(args) if isinstance(args, argparse.Namespace) else dict(args)
    flags = [('planner_preset', '--planner-preset'), ('planner_config', '--planner-config'),
             (_dest('cold_only'), '--planner-cold-start-only')]
    flags += [(_dest(name), flag) for name, (flag, _) in _FLAGS.items()]
    return [flag for dest, flag in flags if values.get(dest) not in (None, False)]


def make_to_controller(args_or_config: Union[PlannerConfig, argparse.Namespace, Mapping[str, Any], None] = None
                       ) -> TOController:
    """The TO-only controller for ``coto evaluate --mode to`` (or the TO half of the CoTO arbiter).

    Accepts a :class:`PlannerConfig`, an argparse namespace from :func:`add_planner_arguments`, a mapping of
    the same ``planner_*`` keys, or None for the defaults. The solver is built here, once.
    """
    config = args_or_config if isinstance(args_or_config, PlannerConfig) else planner_config_from_args(args_or_config)
    return TOController(config)

