"""Typed configuration of the trajectory optimizer (defaults from SPEC.md section 2)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from coto_planner.car_model import RACECAR_REAR_AXLE_TO_COM_M, RACECAR_WHEELBASE_M

#: Solvers the optimizer can be built with. 'fatrop' exploits the stage structure (fastest);
#: 'ipopt' is the paper's solver, warm-started with primal and dual variables.
SOLVERS = ('fatrop', 'ipopt')


@dataclass
class PlannerConfig:
    """Everything that defines the trajectory optimization problem and how it is solved.

    Units are SI: metres, seconds, radians. The cost is the paper's terminal cost
    ``alpha*dx^2 + beta*dy^2 + gamma*dtheta^2`` plus a small quadratic regulariser on the inputs, which
    picks one trajectory among the many that end at the same point and keeps the NLP well posed.
    """

    horizon_steps: int = 20
    """N: number of collocation intervals."""
    step_s: float = 0.05
    """dt: length of one interval [s]; equal to CarFlagRun's control step so stage 1 is the next step."""

    wheelbase_m: float = RACECAR_WHEELBASE_M
    rear_axle_to_com_m: float = RACECAR_REAR_AXLE_TO_COM_M
    """Distance from the driven rear axle to the point the state tracks (the chassis centre of mass)."""

    max_velocity_mps: float = 3.0
    """|v| bound; CarFlagRun's action bound."""
    max_steering_rad: float = 0.7
    """|delta| bound; CarFlagRun's action bound."""
    max_steering_rate_radps: float = 6.0
    """|delta_dot| bound. Measured on CarFlagRun: the steering hinge reaches about 6 rad/s in the
    middle of a full-lock step (see test_planner_sim_agreement / the report), so the plan never asks
    for a faster steering motion than the car can do."""

    weight_x: float = 1.0
    """alpha: terminal weight on the x error [1/m^2]."""
    weight_y: float = 1.0
    """beta: terminal weight on the y error [1/m^2]."""
    weight_heading: float = 0.0
    """gamma: terminal weight on the heading error [1/rad^2]; 0 because a flag has no heading."""
    velocity_regularisation: float = 1e-3
    """Weight of sum(v_k^2) [s^2/m^2]."""
    steering_rate_regularisation: float = 1e-3
    """Weight of sum(omega_k^2) [s^2/rad^2]."""

    goal_radius_m: float = 0.2
    """A goal counts as reached within this distance (CarFlagRun's flag radius); used by time_to_goal."""

    solver: str = 'fatrop'
    time_budget_s: float = 0.025
    """A solve longer than this is treated as late: the previous plan, shifted, is returned (degraded).
    Half of the 0.05 s control period, leaving the other half for simulation and messaging."""

    warm_start: bool = True
    """Start each solve from the previous solution shifted by one stage; False = always cold."""
    tolerance: float = 1e-6
    """Solver convergence tolerance (scaled KKT error)."""
    max_iterations_cold: int = 200
    max_iterations_warm: int = 50
    barrier_init_cold: float = 0.1
    """Initial barrier parameter of a cold solve (the interior-point solvers' default)."""
    barrier_init_warm: float = 1e-3
    """Initial barrier parameter of a warm solve: the guess is already near-optimal, so starting with a
    large barrier would push it back into the interior and waste iterations."""
    bound_push_warm: float = 1e-6
    """How far the warm guess is pushed inside its bounds (a cold start uses the solvers' 1e-2)."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is out of range."""
        def positive(name: str) -> None:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'PlannerConfig.{name} must be a finite number > 0, got {value!r}')

        def non_negative(name: str) -> None:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f'PlannerConfig.{name} must be a finite number >= 0, got {value!r}')

        if not isinstance(self.horizon_steps, int) or isinstance(self.horizon_steps, bool) \
                or not 1 <= self.horizon_steps <= 500:
            raise ValueError(f'PlannerConfig.horizon_steps must be an int in [1, 500], got {self.horizon_steps!r}')
        for name in ('step_s', 'wheelbase_m', 'max_velocity_mps', 'max_steering_rad',
                     'max_steering_rate_radps', 'goal_radius_m', 'time_budget_s', 'tolerance',
                     'barrier_init_cold', 'barrier_init_warm', 'bound_push_warm'):
            positive(name)
        for name in ('rear_axle_to_com_m', 'weight_x', 'weight_y', 'weight_heading',
                     'velocity_regularisation', 'steering_rate_regularisation'):
            non_negative(name)
        if self.rear_axle_to_com_m > self.wheelbase_m:
            raise ValueError('PlannerConfig.rear_axle_to_com_m must not exceed wheelbase_m '
                             f'({self.rear_axle_to_com_m} > {self.wheelbase_m})')
        if self.max_steering_rad >= math.pi / 2:
            raise ValueError(f'PlannerConfig.max_steering_rad must be < pi/2, got {self.max_steering_rad}')
        if self.weight_x + self.weight_y == 0:
            raise ValueError('PlannerConfig.weight_x and weight_y cannot both be 0: the goal would not matter')
        for name in ('max_iterations_cold', 'max_iterations_warm'):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f'PlannerConfig.{name} must be an int >= 1, got {value!r}')
        if self.solver not in SOLVERS:
            raise ValueError(f'PlannerConfig.solver must be one of {SOLVERS}, got {self.solver!r}')
        if not isinstance(self.warm_start, bool):
            raise ValueError(f'PlannerConfig.warm_start must be a bool, got {self.warm_start!r}')

    @property
    def horizon_s(self) -> float:
        """Planned time span N*dt [s]."""
        return self.horizon_steps * self.step_s

    def replace(self, **changes: Any) -> 'PlannerConfig':
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> 'PlannerConfig':
        """Build from a mapping of field names; unknown keys are an error (a typo must not pass silently)."""
        known = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f'unknown planner option(s) {unknown}; known: {sorted(known)}')
        converted = {}
        for name, value in values.items():
            default = known[name].default
            # YAML writes 1 for 1.0 and ROS parameters may arrive as ints: coerce to the field's type.
            if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            converted[name] = value
        return cls(**converted)

    @classmethod
    def from_yaml(cls, path: str | Path) -> 'PlannerConfig':
        """Load from a YAML file: either a flat mapping, or the ROS layout
        ``<node>: {ros__parameters: {...}}`` of ``config/planner.yaml``."""
        import yaml

        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream) or {}
        if not isinstance(document, dict):
            raise ValueError(f'{path}: expected a mapping at the top level')
        for value in document.values():
            if isinstance(value, dict) and 'ros__parameters' in value:
                document = value['ros__parameters']
                break
        return cls.from_dict(document)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
