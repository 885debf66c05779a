"""CarFlagRun: the racecar flag-run environment of CoTO-PPO, with exact shadow simulation (design.md §1).

API summary (everything in SI units, world frame = odom frame, start of every episode at the origin)::

    env = CarFlagRunEnv(CarFlagRunConfig(goal_region='ring'))   # or gymnasium.make('CarFlagRun-v0')
    obs, info = env.reset(seed=1, options={'goal': (1.0, 0.5)})  # options optional
    outcomes = env.simulate([a_to, a_rl])      # -> [ShadowOutcome(reward, observation, state, goal_reached)]
    obs, reward, terminated, truncated, info = env.step(a_to)     # commits a_to's shadow result
    env.car_state(); env.goal; env.episode_step

* action ``[v, delta]``: body velocity in [-3, 3] m/s, steering angle in [-0.7, 0.7] rad (positive =
  left). Out-of-range values are clipped to the bounds (``action_out_of_range='clip'``, default) or
  rejected (``'error'``). NaN/inf or a shape other than (2,) raise ``ValueError``; the env is unchanged
  and stays usable.
* observation, the paper's 7 numbers: ``[distance to goal, heading error in [-pi, pi], steering angle,
  vx, vy, yaw rate, steering rate]`` (velocities in the world frame).
* reward ``gamma_s * Phi(s') - Phi(s)``, ``Phi = -distance to goal``. When the car's centre of mass comes
  within ``goal_radius`` of the flag, the flag moves; that step's reward is measured against the old
  flag (no jump) and its observation against the new one.
* an episode is ``episode_steps`` control steps (200 x 0.05 s), then ``truncated=True``; never
  ``terminated``. Stepping a finished episode raises ``RuntimeError``.
* same seed -> bit-identical episode: every reset restores one snapshot of the settled car taken at
  construction, and goals come only from the seeded ``np_random`` (``simulate`` never draws).

Shadow simulation -- what it costs and why it is done this way (``bench/sim.py`` measures the costs;
docs/design.md, section 6, has one machine's figures). ``saveState`` costs more than a control step (5
physics steps): it serialises the whole world, contact manifolds included, and parses the result back,
which cannot be made cheaper from Python; ``restoreState`` and ``removeState`` cost a small fraction of a
control step; PyBullet holds the GIL throughout, so a save cannot hide behind other work in the same
process. Saves are therefore what to avoid, and the strategy is:

1. ``simulate`` needs a way back to the real state before its second candidate. It keeps a
   *checkpoint*: a snapshot of a recent real state plus the actions committed since. Going back =
   restore + replay those actions (deterministic, so bit-exact). A new snapshot is taken only when
   the checkpoint is ``shadow_checkpoint_interval`` (default 2) or more steps old, so with the default
   every other CoTO step saves and the others replay one control step (cheaper than a save). After a
   reset the start snapshot is the checkpoint: the first step saves nothing. Plain ``step`` calls
   never save. (Optimal interval ~ sqrt(2 * save / (returns per step * control step)): 2 here; use 1
   when a control step costs more than a save, e.g. with 240 Hz physics.)
2. Each candidate runs for one control step; the world is sent back before every candidate but the
   first, and is left holding the LAST candidate's end state.
3. ``step(a)`` with ``a`` bitwise equal to a simulated candidate commits that candidate's cached
   outcome. The last one simulated is committed for free (the world holds it, its motor targets are
   set). An earlier one is re-simulated from the real state: cheaper than snapshotting every
   candidate's end state speculatively (a save each, wasted whenever that candidate loses).
4. ``step`` with any other action sends the world back and simulates it.

Per two-candidate CoTO step: 2 control steps + 0.5 save + 0.5 replayed control step on average (+1
return and 1 control step only when the first candidate wins), versus 2 saves + 3 control steps for
the naive save/step/restore per candidate. Order candidates so that the likelier winner comes last.
``bench/sim.py`` measures these strategies side by side: this one is the cheapest of them (its figures in
docs/design.md, section 6).

Tricks tried and rejected:

* capturing the state by hand (base pose/twist + every joint's q, qdot) and putting it back with the
  ``reset*`` calls costs a fraction of a save, but the contact manifolds are not part of it: the
  continuation differs by 1e-11 after one control step and by metres after 30. Not exact, not used.
* a leaner copy of the URDF (no collision shapes on the internal gear and sensor links, fixed links
  merged) only halves saveState, and departs from the specified model. Not used.
* the remaining saves cannot run concurrently with the planner or policy in the same process
  (PyBullet keeps the GIL); a multi-process trainer can overlap them.

Correctness: with ``deterministicOverlappingPairs=1`` a restored world continues bit for bit, so
simulate-then-step gives exactly the state of step alone (tested on the full PyBullet state).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields
from typing import Any, Callable, Literal, Optional, Sequence

import gymnasium
import numpy as np
from gymnasium import spaces

from coto_config.loading import load_dataclass
from coto_config.options import option

from .racecar import CarState, RacecarPhysics, RacecarWorld

__all__ = ['CarFlagRunConfig', 'CarState', 'ShadowOutcome', 'CarFlagRunEnv', 'observation_from_state',
           'wrap_angle', 'OBSERVATION_NAMES', 'ACTION_NAMES']

GoalRegion = Literal['square', 'ring']
ActionOutOfRange = Literal['clip', 'error']

OBSERVATION_NAMES = ('distance_to_goal', 'heading_error', 'steering_angle', 'vx', 'vy', 'yaw_rate',
                     'steering_rate')
ACTION_NAMES = ('velocity', 'steering_angle')


@dataclass
class CarFlagRunConfig:
    """Every parameter of CarFlagRun, with the defaults of design.md §1 (SI units)."""

    # Each field's metadata is what the sim node declares as parameter ``env.<field>`` (read-only: a change
    # needs a new world); the comments say where a default comes from.
    physics_dt: float = option(0.01, 'PyBullet time step [s]', unit='s', low=0.001, high=0.05)
    physics_steps_per_control: int = option(5, 'physics steps per control step', low=1, high=100)  # 0.05 s, 20 Hz
    episode_steps: int = option(200, 'control steps per episode, then truncated', low=1, high=1_000_000)  # 10 s
    max_velocity: float = option(3.0, 'bound of the commanded body velocity |v| [m/s]', unit='m/s', low=0.1,
                                 high=10.0)
    max_steering: float = option(0.7, 'bound of the commanded steering angle |delta| [rad]', unit='rad',
                                 low=0.05, high=1.0)
    wheel_radius: float = option(0.05, 'wheel radius mapping v to the ring speed [m]', unit='m', low=0.01,
                                 high=0.5)
    goal_radius: float = option(0.2, 'the flag is reached within this distance of the COM [m]', unit='m',
                                low=0.01, high=100.0)
    goal_region: GoalRegion = option('square', "where flags are drawn: 'square' or 'ring' around the start",
                                     choices=('square', 'ring'))            # 'square': the paper
    goal_square_size: float = option(10.0, 'side of the square goal region [m]', unit='m', low=0.1,
                                     high=1000.0)                           # centred on the start
    goal_ring_min_distance: float = option(1.0, 'inner radius of the ring goal region [m]', unit='m', low=0.0,
                                           high=1000.0)                     # uniform over the annulus' area
    goal_ring_max_distance: float = option(5.0, 'outer radius of the ring goal region [m]', unit='m',
                                           low=0.01, high=1000.0)
    reward_gamma: float = option(1.0, "gamma_s of the reward gamma_s * Phi(s') - Phi(s)", low=0.01, high=1.0)
    action_out_of_range: ActionOutOfRange = option(
        'clip', "out-of-range commands: 'clip' to the bounds or 'error'", choices=('clip', 'error'))
    drive_motor_max_torque: float = option(20.0, 'maximum torque of each differential ring motor [N m]',
                                           unit='N m', low=0.1, high=1000.0)   # reaches 3 m/s in ~1 s
    steering_motor_max_torque: float = option(10.0, 'maximum torque of each steering hinge motor [N m]',
                                              unit='N m', low=0.1, high=1000.0)  # the URDF's effort limit
    steering_position_gain: float = option(0.3, 'steering POSITION_CONTROL position gain', low=0.001,
                                           high=10.0)                       # a 0.7 rad step in ~0.1 s
    steering_velocity_gain: float = option(1.0, 'steering POSITION_CONTROL velocity gain', low=0.0, high=10.0)
    gear_constraint_erp: float = option(0.8, 'error reduction of the differential gear constraints', low=0.01,
                                        high=1.0)                           # see racecar.py
    solver_iterations: int = option(50, 'Bullet constraint solver iterations', low=1, high=1000)  # Bullet's
    settle_duration: float = option(0.5, 'time the car rests before the start snapshot [s]', unit='s',
                                    low=0.0, high=10.0)
    shadow_checkpoint_interval: int = option(   # see the module docstring
        2, 'simulate: snapshot the real state at most every this many steps, replay the steps since', low=1,
        high=100)

    def __post_init__(self) -> None:
        positive = ('physics_dt', 'max_velocity', 'max_steering', 'wheel_radius', 'goal_radius',
                    'goal_square_size', 'drive_motor_max_torque', 'steering_motor_max_torque',
                    'steering_position_gain', 'gear_constraint_erp')
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a positive finite number, got {value!r}')
        for name in ('physics_steps_per_control', 'episode_steps', 'solver_iterations',
                     'shadow_checkpoint_interval'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'{name} must be a positive integer, got {value!r}')
        if not 0.0 <= self.goal_ring_min_distance < self.goal_ring_max_distance:
            raise ValueError('goal ring needs 0 <= goal_ring_min_distance < goal_ring_max_distance, got '
                             f'{self.goal_ring_min_distance} and {self.goal_ring_max_distance}')
        if self.goal_region not in ('square', 'ring'):
            raise ValueError(f"goal_region must be 'square' or 'ring', got {self.goal_region!r}")
        if self.action_out_of_range not in ('clip', 'error'):
            raise ValueError(f"action_out_of_range must be 'clip' or 'error', got {self.action_out_of_range!r}")
        if not (math.isfinite(self.reward_gamma) and 0.0 < self.reward_gamma <= 1.0):
            raise ValueError(f'reward_gamma must be in (0, 1], got {self.reward_gamma!r}')
        if self.steering_velocity_gain < 0 or self.settle_duration < 0:
            raise ValueError('steering_velocity_gain and settle_duration must be >= 0')

    @property
    def control_dt(self) -> float:
        """Duration of one control step, s (0.05 by default)."""
        return self.physics_dt * self.physics_steps_per_control

    def physics(self) -> RacecarPhysics:
        """The subset of parameters the PyBullet world needs."""
        names = {f.name for f in fields(RacecarPhysics)} - {'gravity'}
        return RacecarPhysics(**{name: getattr(self, name) for name in names})

    @classmethod
    def from_dict(cls, data: dict[str, Any], overrides: Any = None) -> 'CarFlagRunConfig':
        """Defaults overlaid with ``data`` then ``overrides`` (see :func:`coto_config.loading.load_dataclass`)."""
        return load_dataclass(cls, data, overrides)

    @classmethod
    def from_yaml(cls, path: str | os.PathLike, overrides: Any = None,
                  section: Optional[str] = None) -> 'CarFlagRunConfig':
        """Defaults overlaid with a YAML file (optionally one ``section`` of it) then ``overrides``."""
        return load_dataclass(cls, path, overrides, section=section)


@dataclass(frozen=True, eq=False)
class ShadowOutcome:
    """What one control step with a candidate action would give, from the current real state.

    ``reward`` is measured against the current goal; ``observation`` is what ``step`` would return
    (against the next goal if this candidate reaches the current one). ``observation`` is read-only.
    """

    reward: float
    observation: np.ndarray
    state: CarState
    goal_reached: bool


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to [-pi, pi]."""
    return math.remainder(angle, 2.0 * math.pi)


def observation_from_state(state: CarState, goal: Sequence[float]) -> np.ndarray:
    """The paper's 7-number observation of ``state`` relative to ``goal = (gx, gy)``."""
    dx, dy = goal[0] - state.x, goal[1] - state.y
    heading_error = wrap_angle(math.atan2(dy, dx) - state.yaw)
    return np.array([math.hypot(dx, dy), heading_error, state.steering_angle, state.vx, state.vy,
                     state.yaw_rate, state.steering_rate], dtype=np.float64)


@dataclass
class _Checkpoint:
    """A snapshot of an earlier real state and the actions committed since: the way back to the real state.

    Restoring ``snapshot`` and re-running ``replay`` reproduces the current real state bit for bit.
    """

    snapshot: int
    owned: bool                      # False for the start snapshot, which every reset reuses
    replay: list[np.ndarray] = field(default_factory=list)


#: ``_ShadowCache.world_holds`` after :meth:`CarFlagRunEnv.shadow_continuation`: the world holds a state past
#: a candidate's end state, neither the real state nor any candidate's (no action's bytes are empty).
_CONTINUED = b''


@dataclass
class _ShadowCache:
    """Candidates simulated from the current real state."""

    outcomes: dict[bytes, ShadowOutcome] = field(default_factory=dict)
    # Which candidate's end state the PyBullet world holds now; None = it holds the real state.
    world_holds: Optional[bytes] = None


class CarFlagRunEnv(gymnasium.Env):
    """The CarFlagRun Gymnasium environment with :meth:`simulate` (see the module docstring)."""

    # 'human' is not offered: it would need a display, and check_env opens every advertised mode.
    # The PyBullet GUI is the ``gui=True`` flag instead.
    metadata = {'render_modes': ['rgb_array'], 'render_fps': 20}

    def __init__(self, config: Optional[CarFlagRunConfig] = None, render_mode: Optional[str] = None,
                 gui: bool = False, **config_overrides: Any) -> None:
        """``config_overrides`` are CarFlagRunConfig fields, e.g. ``gymnasium.make(..., goal_region='ring')``.

        ``render_mode='rgb_array'`` renders a chase-camera image offscreen; ``gui=True`` opens the
        PyBullet GUI (one per process, needs a display). Both add a visual flag marker, which makes
        snapshots slower.
        """
        base = config if config is not None else CarFlagRunConfig()
        if config_overrides:
            base = load_dataclass(CarFlagRunConfig, {**_config_dict(base), **config_overrides})
        if render_mode is not None and render_mode not in self.metadata['render_modes']:
            raise ValueError(f'render_mode must be one of {self.metadata["render_modes"]} or None, got {render_mode!r}')
        self.config = base
        self.render_mode = render_mode
        self.metadata = {**self.metadata, 'render_fps': round(1.0 / base.control_dt)}

        self.action_space = spaces.Box(low=np.array([-base.max_velocity, -base.max_steering]),
                                       high=np.array([base.max_velocity, base.max_steering]), dtype=np.float64)
        inf = np.inf
        self.observation_space = spaces.Box(low=np.array([0.0, -math.pi, -inf, -inf, -inf, -inf, -inf]),
                                            high=np.array([inf, math.pi, inf, inf, inf, inf, inf]),
                                            dtype=np.float64)
        self._action_low = self.action_space.low.copy()
        self._action_high = self.action_space.high.copy()

        self._world = RacecarWorld(base.physics(), gui=gui)
        self._start_snapshot = self._world.save()
        self._start_state = self._world.read_state()
        self._goal_marker = self._world.add_goal_marker() if (render_mode is not None or gui) else None
        if self._goal_marker is not None:
            # The marker is part of the world from now on: take the start snapshot again with it.
            self._world.remove(self._start_snapshot)
            self._start_snapshot = self._world.save()

        self._shadow: Optional[_ShadowCache] = None
        self._checkpoint: Optional[_Checkpoint] = None
        self._episode_running = False
        self._step = 0
        self._goals_reached = 0
        self._state = self._start_state
        self._goal = np.zeros(2)
        self._next_goal = np.zeros(2)
        self._distance = 0.0

    # ------------------------------------------------------------------ accessors
    def car_state(self) -> CarState:
        """The real car state (never a shadow candidate's)."""
        return self._state

    @property
    def goal(self) -> np.ndarray:
        """Current flag position ``[gx, gy]`` in m (a copy)."""
        return self._goal.copy()

    @property
    def episode_step(self) -> int:
        """Control steps taken in this episode (0 after reset)."""
        return self._step

    @property
    def goals_reached(self) -> int:
        """Flags reached in this episode."""
        return self._goals_reached

    @property
    def distance_to_goal(self) -> float:
        """Distance from the car's COM to the current flag, m."""
        return self._distance

    @property
    def episode_active(self) -> bool:
        """True between ``reset`` and the truncating step: ``step``/``simulate`` are allowed."""
        return self._episode_running

    @property
    def world(self) -> RacecarWorld:
        """The PyBullet world (for tests and benchmarks: e.g. ``full_physics_state()``)."""
        return self._world

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict[str, Any]] = None):
        """Start an episode at the origin. ``options={'goal': (gx, gy)}`` places the first flag."""
        first_goal = None
        if options:
            unknown = set(options) - {'goal'}
            if unknown:
                raise ValueError(f'unknown reset option(s) {sorted(unknown)}; supported: goal')
            if options.get('goal') is not None:
                first_goal = np.asarray(options['goal'], dtype=np.float64)
                if first_goal.shape != (2,) or not np.all(np.isfinite(first_goal)):
                    raise ValueError(f"reset option 'goal' must be two finite numbers, got {options['goal']!r}")
        super().reset(seed=seed)
        self._discard_shadow()
        self._discard_checkpoint()
        self._world.restore(self._start_snapshot)
        # The start snapshot is the first checkpoint: the first shadow step of an episode saves nothing.
        self._checkpoint = _Checkpoint(snapshot=self._start_snapshot, owned=False)
        self._world.apply_command(0.0, 0.0)
        self._state = self._start_state
        self._goal = first_goal.copy() if first_goal is not None else self._draw_goal()
        self._next_goal = self._draw_goal()
        self._distance = _distance(self._state, self._goal)
        self._step = 0
        self._goals_reached = 0
        self._episode_running = True
        self._update_marker()
        return observation_from_state(self._state, self._goal), self._info(goal_reached=False)

    def step(self, action):
        self._require_running('step')
        action = self.validate_action(action)
        key = action.tobytes()
        shadow = self._shadow
        outcome = shadow.outcomes.get(key) if shadow is not None else None
        if outcome is not None:
            if shadow.world_holds != key:
                # Not the last simulated candidate: run it again from the real state (cheaper than
                # having saved its end state, see the module docstring). Same inputs, same bits.
                self._return_to_real_state()
                self._world.control_step(action[0], action[1])
        else:
            if shadow is not None and shadow.world_holds is not None:
                self._return_to_real_state()
            self._world.control_step(action[0], action[1])
            outcome = self._evaluate()
        self._commit(outcome, action)
        truncated = self._step >= self.config.episode_steps
        if truncated:
            self._episode_running = False
        return (np.array(outcome.observation), outcome.reward, False, truncated,
                self._info(goal_reached=outcome.goal_reached))

    def render(self):
        if self.render_mode == 'rgb_array':
            return self._world.render_rgb()
        return None

    def close(self) -> None:
        world = getattr(self, '_world', None)
        if world is not None:
            self._discard_shadow()
            self._discard_checkpoint()
            world.close()

    # ------------------------------------------------------------------ shadow simulation
    def simulate(self, actions: Sequence[Any]) -> list[ShadowOutcome]:
        """One control step of each candidate from the current real state; the real state is untouched.

        Every action is validated first (same rules as :meth:`step`); an invalid one raises
        ``ValueError`` before anything is simulated. Candidates equal to one already simulated from
        this state are not simulated again. Calling ``step`` with one of them afterwards commits its
        outcome, bit for bit what ``step`` alone would have given.
        """
        self._require_running('simulate')
        if isinstance(actions, np.ndarray) and actions.ndim == 1:
            raise ValueError('simulate expects a sequence of actions, e.g. [[v1, d1], [v2, d2]], '
                             f'got a single array of shape {actions.shape}')
        validated = [self.validate_action(action) for action in actions]
        if not validated:
            return []
        if self._shadow is None:
            # The world holds the real state here. Keep a way back to it: a checkpoint young enough to
            # replay, or else a snapshot of this very state.
            if self._checkpoint is None or len(self._checkpoint.replay) >= self.config.shadow_checkpoint_interval:
                self._discard_checkpoint()
                self._checkpoint = _Checkpoint(snapshot=self._world.save(), owned=True)
            self._shadow = _ShadowCache()
        shadow = self._shadow
        results = []
        for action in validated:
            key = action.tobytes()
            outcome = shadow.outcomes.get(key)
            if outcome is None:
                if shadow.world_holds is not None:
                    self._return_to_real_state()
                self._world.control_step(action[0], action[1])
                shadow.world_holds = key
                outcome = self._evaluate()
                shadow.outcomes[key] = outcome
            results.append(outcome)
        return results

    def shadow_continuation(self, action: Any, next_action: Callable[[int, CarState, np.ndarray], Any],
                            steps: int) -> tuple[np.ndarray, CarState]:
        """Where the car would go if it took ``action`` now and then ``steps`` control steps chosen by
        ``next_action``: the centre-of-mass positions [m], shape (steps + 1, 2), row 0 at ``action``'s end state
        (:meth:`simulate`'s outcome, bit for bit), row k after the k-th following step; and the last state.

        ``next_action(k, state, observation)`` (k = 0 .. steps - 1; ``observation`` against the current flag,
        which stays where it is) returns the command of the next step, validated as :meth:`step` validates
        one, or ``None`` to stop there: the remaining rows then repeat the last position. The real state, the
        flags, the random stream and the shadow outcomes are untouched; ``step`` with a simulated candidate
        afterwards re-simulates it from the real state (one control step). The arbiter's horizon comparison
        (``coto_arbiter.arbitration.Comparison.HORIZON``) values each candidate by this path.
        """
        self._require_running('shadow_continuation')
        action = self.validate_action(action)
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f'steps must be a whole number >= 0, got {steps!r}')
        key = action.tobytes()
        outcome = self.simulate([action])[0]
        shadow = self._shadow
        if shadow.world_holds != key:
            self._return_to_real_state()
            self._world.control_step(action[0], action[1])
        shadow.world_holds = _CONTINUED
        state = outcome.state
        path = np.empty((int(steps) + 1, 2))
        path[0] = (state.x, state.y)
        for k in range(int(steps)):
            command = next_action(k, state, observation_from_state(state, self._goal))
            if command is None:
                path[k + 1:] = path[k]
                break
            command = self.validate_action(command)
            self._world.control_step(command[0], command[1])
            state = self._world.read_state()
            path[k + 1] = (state.x, state.y)
        return path, state

    def validate_action(self, action: Any) -> np.ndarray:
        """``action`` as a fresh float64 array of shape (2,), clipped or rejected per the config.

        Raises ``ValueError`` for a wrong shape, NaN/inf, or (with ``action_out_of_range='error'``)
        a value outside ``[-max_velocity, max_velocity] x [-max_steering, max_steering]``.
        """
        try:
            array = np.array(action, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError('action must be two numbers [velocity m/s, steering angle rad], '
                             f'got {action!r}') from error
        if array.shape != (2,):
            raise ValueError('action must have shape (2,) = [velocity m/s, steering angle rad], '
                             f'got shape {array.shape}')
        if not np.all(np.isfinite(array)):
            raise ValueError(f'action must be finite, got {array.tolist()}')
        if np.any(array < self._action_low) or np.any(array > self._action_high):
            if self.config.action_out_of_range == 'error':
                raise ValueError(f'action {array.tolist()} is outside the bounds '
                                 f'|v| <= {self.config.max_velocity} m/s, |delta| <= {self.config.max_steering} rad')
            np.clip(array, self._action_low, self._action_high, out=array)
        return array

    # ------------------------------------------------------------------ internals
    def _require_running(self, what: str) -> None:
        if not self._episode_running:
            if self._step == 0:
                raise RuntimeError(f'call reset() before {what}()')
            raise RuntimeError(f'the episode is over after {self._step} steps: call reset() before {what}()')

    def _evaluate(self) -> ShadowOutcome:
        """Outcome of the control step the world has just taken from the real state."""
        state = self._world.read_state()
        distance_old_goal = _distance(state, self._goal)
        reward = self._distance - self.config.reward_gamma * distance_old_goal
        goal_reached = distance_old_goal <= self.config.goal_radius
        observation = observation_from_state(state, self._next_goal if goal_reached else self._goal)
        observation.flags.writeable = False
        return ShadowOutcome(reward=float(reward), observation=observation, state=state, goal_reached=goal_reached)

    def _commit(self, outcome: ShadowOutcome, action: np.ndarray) -> None:
        self._shadow = None
        checkpoint = self._checkpoint
        if checkpoint is not None:
            checkpoint.replay.append(action)
            if len(checkpoint.replay) >= self.config.shadow_checkpoint_interval:
                # Too old to replay: the next simulate() saves afresh. Free it now (no growth over the
                # plain steps of a long episode).
                self._discard_checkpoint()
        self._state = outcome.state
        if outcome.goal_reached:
            self._goal = self._next_goal
            self._next_goal = self._draw_goal()
            self._goals_reached += 1
            self._update_marker()
        self._distance = _distance(self._state, self._goal)
        self._step += 1

    def _discard_shadow(self) -> None:
        # The world may hold a candidate's end state; callers restore or overwrite as they need.
        self._shadow = None

    def _discard_checkpoint(self) -> None:
        if self._checkpoint is not None and self._checkpoint.owned:
            self._world.remove(self._checkpoint.snapshot)
        self._checkpoint = None

    def _return_to_real_state(self) -> None:
        """Put the world back in the real state: restore the checkpoint, replay what followed it."""
        checkpoint = self._checkpoint
        self._world.restore(checkpoint.snapshot)
        for action in checkpoint.replay:
            self._world.control_step(action[0], action[1])

    def _draw_goal(self) -> np.ndarray:
        start = np.array([self._start_state.x, self._start_state.y])
        if self.config.goal_region == 'square':
            half = 0.5 * self.config.goal_square_size
            return start + self.np_random.uniform(-half, half, size=2)
        # Uniform over the annulus' area: radius with density proportional to r.
        r_min, r_max = self.config.goal_ring_min_distance, self.config.goal_ring_max_distance
        radius = math.sqrt(self.np_random.uniform(r_min * r_min, r_max * r_max))
        bearing = self.np_random.uniform(-math.pi, math.pi)
        return start + radius * np.array([math.cos(bearing), math.sin(bearing)])

    def _info(self, goal_reached: bool) -> dict[str, Any]:
        return {'goal': self._goal.copy(), 'state': self._state, 'goals_reached': self._goals_reached,
                'step': self._step, 'goal_reached': goal_reached, 'distance_to_goal': self._distance,
                'sim_time': self._step * self.config.control_dt}

    def _update_marker(self) -> None:
        if self._goal_marker is not None:
            self._world.move_marker(self._goal_marker, float(self._goal[0]), float(self._goal[1]))


def _distance(state: CarState, goal: np.ndarray) -> float:
    return math.hypot(float(goal[0]) - state.x, float(goal[1]) - state.y)


def _config_dict(config: CarFlagRunConfig) -> dict[str, Any]:
    return {f.name: getattr(config, f.name) for f in fields(config)}
