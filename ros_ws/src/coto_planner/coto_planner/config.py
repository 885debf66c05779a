"""Typed configuration of the trajectory optimizer and of the plan-to-command mapping.

One dataclass, :class:`PlannerConfig`, with design.md §2's defaults. Each field carries its description,
unit and valid range as metadata, so the command line (``coto_planner.evaluation``), the ROS parameters
(``coto_planner.planner_node``) and validation all read the same numbers.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from coto_config.loading import load_dataclass
from coto_config.options import check_options, option, option_fields

from coto_planner.car_model import RACECAR_REAR_AXLE_TO_COM_M, RACECAR_WHEELBASE_M

#: Solvers the optimizer can be built with. 'fatrop' exploits the stage structure (fastest);
#: 'ipopt' is the paper's solver, warm-started with primal and dual variables.
SOLVERS = ('fatrop', 'ipopt')
#: Ways to turn the planned steering angle into the hinge's position target (see to_controller).
STEERING_COMMANDS = ('planned', 'end_lag_compensated', 'mean_lag_compensated')


def _option(default: Any, description: str, low: float | None = None, high: float | None = None,
            choices: tuple[str, ...] | None = None, unit: str = '') -> Any:
    """A PlannerConfig field: the shared option metadata (coto_config.options; ``unit`` SI, shown after the
    description as ``[unit]``). Every field may change while the planner node runs (it rebuilds its optimizer),
    hence ``runtime``."""
    return option(default, description, unit=unit, low=low, high=high, choices=choices, runtime=True)


@dataclass
class PlannerConfig:
    """Everything that defines the trajectory optimization, how it is solved, and how a plan becomes a command.

    Units are SI: metres, seconds, radians. The cost is the paper's terminal cost
    ``alpha*dx^2 + beta*dy^2 + gamma*dtheta^2`` plus a small quadratic regulariser on the inputs, which
    picks one trajectory among the many that end at the same point and keeps the NLP well posed.
    """

    # --- problem ---------------------------------------------------------------------------------
    horizon_steps: int = _option(20, 'N: number of collocation intervals of the plan', 1, 200)
    step_s: float = _option(0.05, 'dt: length of one collocation interval (CarFlagRun control step)',
                            0.005, 1.0, unit='s')
    wheelbase_m: float = _option(RACECAR_WHEELBASE_M, 'rear axle to steering hinges', 0.05, 5.0, unit='m')
    rear_axle_to_com_m: float = _option(RACECAR_REAR_AXLE_TO_COM_M,
                                        'rear axle to the tracked point, the chassis centre of mass',
                                        0.0, 5.0, unit='m')
    max_velocity_mps: float = _option(3.0, '|v| bound (CarFlagRun action bound)', 0.01, 20.0, unit='m/s')
    max_steering_rad: float = _option(0.7, '|delta| bound (CarFlagRun action bound)', 0.01, 1.5, unit='rad')
    max_steering_rate_radps: float = _option(
        8.0, '|delta_dot| bound; the racecar hinge covers 0.58 of a 0.7 rad step in one '
             '0.05 s control step (about 12 rad/s on average, a first-order lag of 0.028 s), so 8 rad/s '
             'keeps the planned steering motion within what the hinge can follow', 0.01, 100.0, unit='rad/s')
    max_acceleration_mps2: float = _option(
        0.0, 'a_max: bound on the planned speed change, |v_0 - v_measured| <= a_max*dt and '
             '|v_{k+1} - v_k| <= a_max*dt, with v_measured the car\'s signed forward speed (the racecar '
             'accelerates at ~5-6 m/s^2); 0 = off, the paper\'s kinematic model in which the speed '
             'changes instantly', 0.0, 1000.0, unit='m/s^2')
    weight_x: float = _option(1.0, 'alpha: terminal weight on the x error', 0.0, 1e6, unit='1/m^2')
    weight_y: float = _option(1.0, 'beta: terminal weight on the y error', 0.0, 1e6, unit='1/m^2')
    weight_heading: float = _option(0.0, 'gamma: terminal weight on the heading error '
                                         '(0: a flag has no heading)', 0.0, 1e6, unit='1/rad^2')
    stage_distance_weight: float = _option(
        0.0, 'weight of the running cost dt * sum_k |p_k - g|^2; 0 = the paper\'s terminal-only '
             'cost, with which a reachable goal is planned for the end of the horizon', 0.0, 1e6,
        unit='1/(m^2 s)')
    velocity_regularisation: float = _option(1e-3, 'weight of sum(v_k^2)', 0.0, 10.0, unit='s^2/m^2')
    steering_rate_regularisation: float = _option(1e-3, 'weight of sum(omega_k^2)', 0.0, 10.0,
                                                  unit='s^2/rad^2')
    goal_radius_m: float = _option(0.2, 'a goal counts as reached within this distance (time-to-goal)',
                                   0.01, 10.0, unit='m')

    # --- solver ----------------------------------------------------------------------------------
    solver: str = _option('fatrop', 'NLP solver: fatrop (structure-exploiting) or ipopt', choices=SOLVERS)
    time_budget_s: float = _option(
        0.025, 'a solve longer than this is late: the previous plan, shifted, is returned (degraded); '
               'half the 0.05 s control period, leaving the rest for simulation and messaging', 1e-6, 10.0,
        unit='s')
    warm_start: bool = _option(True, 'start each solve from the previous solution shifted by one stage')
    tolerance: float = _option(1e-6, 'solver convergence tolerance (KKT error and constraint violation)',
                               1e-12, 1e-1)
    max_iterations_cold: int = _option(200, 'iteration limit of a cold solve', 1, 10000)
    max_iterations_warm: int = _option(50, 'iteration limit of a warm solve', 1, 10000)
    barrier_init_cold: float = _option(0.1, 'initial barrier parameter of a cold solve (solver default)',
                                       1e-12, 1e3)
    barrier_init_warm: float = _option(
        1e-3, 'initial barrier parameter of a warm solve: the guess is near-optimal, a large barrier '
              'would push it back into the interior and waste iterations', 1e-12, 1e3)
    bound_push_warm: float = _option(1e-6, 'how far a warm guess is pushed inside its bounds '
                                           '(a cold start uses the solvers\' 1e-2)', 1e-12, 0.5)

    warm_start_max_offset_m: float = _option(
        10.0, 'a warm start whose first stage is farther than this from the measured position is dropped and '
              'the solve starts cold, as after a reset: the shifted plan is no guess for a teleported car, '
              'and from a far-off guess fatrop can iterate without end (a control step moves the car by '
              'centimetres)', 0.0, 1e7, unit='m')
    solve_timeout_s: float = _option(
        0.5, 'hard bound on one plan where the solve runs in a worker process (the planner node): a solve '
             'still running after max(this, time_budget_s) is abandoned, its worker killed and replaced, and '
             'the previous plan, shifted, is returned (degraded); fatrop has no wall-time limit of its own. '
             'Ignored by the in-process optimizer, which cannot interrupt its solver', 1e-3, 600.0, unit='s')
    failed_solve_limit: int = _option(
        3, 'planner node: at most this many solves in any failed_solve_window_s may run past the hard bound '
           '(each costs solve_timeout_s of solver CPU and a new worker, about a second of CPU in all); once '
           'this many have, each request is answered at once with the previous plan shifted (degraded, '
           'status "solver paused: ...") without solving, until the oldest leaves the window [count]; '
           '0 = no limit. Late solves and requests that fail validation are not counted (they cost at most '
           'the time budget). Ignored by the in-process optimizer', 0, 1000)
    failed_solve_window_s: float = _option(
        30.0, 'planner node: the sliding window of failed_solve_limit', 0.1, 3600.0, unit='s')

    escape_attempts: int = _option(
        2, 'when a solve fails or its plan closes less than stall_progress_ratio of the distance the '
           'horizon allows (a saddle or poor local minimum, e.g. creeping with the goal abeam), retry cold '
           'from this many constant-input rollouts and keep the cheapest plan (0: never)', 0, 6)
    stall_progress_ratio: float = _option(
        0.5, 'a plan is stalled when it closes less than this share of min(distance - goal radius, '
             'v_max * N * dt)', 0.0, 1.0)

    # --- plan -> command (see coto_planner.to_controller) -----------------------------------------
    steering_command: str = _option(
        'mean_lag_compensated', 'how the planned steering becomes the steering target: planned (delta_1 '
        'as is), end_lag_compensated (the hinge reaches delta_1 at the end of the step) or '
        'mean_lag_compensated (its mean angle over the step is delta_1, as backward Euler assumes)',
        choices=STEERING_COMMANDS)
    steering_lag_s: float = _option(
        0.028, 'time constant of the steering hinge as a first-order lag (measured on CarFlagRun)',
        0.0, 1.0, unit='s')
    velocity_command_stage: int = _option(
        0, 'plan stage whose velocity is commanded (0: this step; k > 0 looks ahead k steps)', 0, 199)
    cold_start_on_new_goal: bool = _option(
        True, 'TO controller: start cold when the goal moves (a new flag): the shifted plan aims at the '
              'old flag, and a cold start with the cold options has the shorter tail')

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is out of range or of the wrong type."""
        check_options(self)
        if self.rear_axle_to_com_m > self.wheelbase_m:
            raise ValueError('PlannerConfig.rear_axle_to_com_m must not exceed wheelbase_m '
                             f'({self.rear_axle_to_com_m} > {self.wheelbase_m})')
        if self.velocity_command_stage >= self.horizon_steps:
            raise ValueError(f'PlannerConfig.velocity_command_stage ({self.velocity_command_stage}) must be '
                             f'< horizon_steps ({self.horizon_steps})')
        if self.weight_x + self.weight_y == 0:
            raise ValueError('PlannerConfig.weight_x and weight_y cannot both be 0: the goal would not matter')

    @property
    def acceleration_limited(self) -> bool:
        """The plan's speed changes at most ``max_acceleration_mps2`` (off when it is 0)."""
        return self.max_acceleration_mps2 > 0.0

    @property
    def horizon_s(self) -> float:
        """Planned time span N*dt [s]."""
        return self.horizon_steps * self.step_s

    def replace(self, **changes: Any) -> 'PlannerConfig':
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], base: 'PlannerConfig | None' = None) -> 'PlannerConfig':
        """Build from a mapping of field names over ``base`` (defaults if None); unknown keys are an error
        (a typo must not pass silently). :func:`coto_config.loading.load_dataclass`."""
        return load_dataclass(cls, values, base=base)

    @classmethod
    def from_yaml(cls, path: str | Path, base: 'PlannerConfig | None' = None) -> 'PlannerConfig':
        """Load from a YAML file: a flat mapping, or the ROS layout ``<node or /**>: {ros__parameters: {...}}``
        of ``config/planner.yaml``, from which only planner fields are read (node-only parameters such as the
        frame name are skipped)."""
        return load_dataclass(cls, path, base=base)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def option_specs() -> list[dataclasses.Field]:
    """The fields of :class:`PlannerConfig` with their metadata (``coto_config.options.option_of``)."""
    return option_fields(PlannerConfig)
