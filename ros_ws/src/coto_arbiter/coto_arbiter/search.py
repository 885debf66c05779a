"""The ceiling: a search over action sequences in CarFlagRun's exact simulator, replanned every control step.

What it is for. The TO, pure PPO and CoTO-PPO reach 18-20 m of progress per 10 s episode; the task allows at
most 30 (3 m/s for 10 s). :class:`SearchController` measures how much of the gap any controller could close:
it is not limited to real time, and it values every candidate in the environment's own physics
(``CarFlagRunEnv.shadow_continuation``), so nothing is lost to a model. Its only limits are its compute per step
(fixed by :class:`SearchConfig`, checked for convergence by ``bench/ceiling.py``) and what a controller may know.

The algorithm, per control step (a sample-based model-predictive search, an elitist evolution strategy):

1. **Warm starts**, each simulated in the exact physics for the horizon (``horizon_steps``, cut at the
   episode's end) and valued (below):
   * the previous step's ``previous_elites`` best sequences, shifted by one step (the executed first action
     dropped, the last one repeated): the best of them continues the trajectory the last step chose, so the
     search never forgets a good plan;
   * the TO's closed loop: this step's TO action, then the TO re-solving from the simulated car every step
     (as the horizon arbitration continues it; the TO's own warm start is left as it was);
   * the policy's closed loop: its deterministic action from each simulated observation;
   * two pursuit closed loops: full speed forward steering by the heading error, and full speed in reverse
     steering the rear toward the flag (the plain ways to any flag, whatever the elites have drifted to).
   Closed-loop rollouts are recorded as the action sequences they executed, so they are perturbed like the rest.
2. **Perturbation rounds**: the rollouts left of ``samples`` are split into ``rounds`` rounds. In each, every
   new sequence is one of the current elites (the ``elites`` best evaluated so far this step, taken in turn)
   plus Gaussian noise drawn at knots ``knot_steps`` apart and interpolated linearly between them (per-step white
   noise would mostly be filtered out by the motors), clipped to the action bounds. The noise shrinks by
   ``noise_decay`` each round: broad search first, refinement last.
3. **Execute** the first action of the best sequence evaluated; keep the elites for the next step.

Every value is measured in the simulator: a sequence's value is the env's own reward summed over the horizon
toward the current flag (``d_0 - d_end``), plus a terminal term for what the horizon leaves. Its currency is the
metre of progress a car at top speed ``v_max`` would make, so arriving and not arriving compare on one scale:

* the loss toward a flag from a state (car at ``p``, heading ``theta``, velocity ``v``) is the excess of the
  turn-then-straight way to the flag's edge over the straight distance (``way_to_go_lengths``, the length
  ``coto_planner.time_to_goal`` times, steering taken as instant), plus the speed the car still has to gain
  toward it, ``(v_max - u)^2 / (2 a)`` for the closing speed ``u`` in [-v_max, v_max] and acceleration
  ``acceleration_mps2`` (what a car accelerating from ``u`` loses against one already at top speed);
* the next flag is unknown but its distribution is a rule of the env: the expected loss toward it is the mean
  loss over ``next_flag_grid`` x ``next_flag_grid`` virtual flags spread evenly over the region flags are
  drawn from (``virtual_flags``; not the env's random stream);
* a rollout that reaches the flag after ``k`` steps is worth the exact progress ``d_0 - d_k`` plus
  ``arrival_credit_mps`` for every second of the horizon left, less the expected next-flag loss from its
  arrival state; when the horizon reaches the episode's end, instead of that, the progress toward the virtual
  flags that the speed ramp allows in the time left, less each turn's excess as far as that time allows;
* a rollout whose horizon reaches the episode's end without arriving is worth its progress: that is all the
  reward there is;
* any other rollout is worth ``d_0 - r - way_to_go - speed_deficit - approach_loss``: minus its estimated time to
  arrival at top speed, and the expected next-flag loss at its estimated arrival (on the flag's edge, at top
  speed along the line from its end position, forward or in reverse as it is moving).

The information constraint: a controller may know the car's state, the current flag, the time (step) and the
rules of the environment, never the next flag. The search reads ``env.car_state()``, ``env.goal``,
``env.episode_step`` and ``env.config``; its rollouts are ``shadow_continuation`` paths (positions and the end
state), whose observations are against the current flag, which never moves inside a continuation. It never reads
a ``ShadowOutcome``'s observation (against the next flag when the candidate arrives) nor anything private of the
env, and it draws only from its own random stream, seeded at every reset from ``seed`` and the episode's first
flag (so an episode's result does not depend on which episodes ran before it). The env's random stream, flags
and real state are untouched (``shadow_continuation``'s contract; ``test_search.py`` checks all three).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from coto_config.options import check_options, option

__all__ = ['SearchConfig', 'SearchController', 'Sequence']

#: Where a sequence came from (the per-step info counts which source won).
SOURCES = ('previous', 'to', 'policy', 'pursuit', 'perturbed')


@dataclass
class SearchConfig:
    """The search's compute per step (``samples`` x ``horizon_steps`` control steps of physics) and its rules."""

    horizon_steps: int = option(40, 'control steps each candidate is simulated for (cut at the episode end)',
                                low=1, high=1000)
    samples: int = option(32, 'rollouts in the exact simulator per control step, warm starts included',
                          low=1, high=100_000)
    rounds: int = option(3, 'perturbation rounds the rollouts left after the warm starts are split into',
                         low=1, high=1000)
    elites: int = option(4, 'best sequences of the step that the perturbations start from', low=1, high=1000)
    previous_elites: int = option(4, "previous step's best sequences, shifted by one step, evaluated first",
                                  low=0, high=1000)
    to_warm_start: bool = option(True, "evaluate the TO's closed loop (needs a planner)")
    policy_warm_start: bool = option(True, "evaluate the policy's deterministic closed loop (needs a policy)")
    knot_steps: int = option(5, 'perturbations are drawn at knots this many steps apart, linear between',
                             low=1, high=1000)
    velocity_noise_mps: float = option(1.0, 'standard deviation of the first round\'s velocity perturbation',
                                       unit='m/s', low=0.0, high=10.0)
    steering_noise_rad: float = option(0.3, 'standard deviation of the first round\'s steering perturbation',
                                       unit='rad', low=0.0, high=2.0)
    noise_decay: float = option(0.5, 'each round\'s noise is this share of the previous round\'s', low=0.0,
                                high=1.0)
    pursuit_warm_starts: bool = option(True, 'evaluate two pursuit closed loops: full speed forward steering '
                                             'toward the flag, and full speed in reverse steering the rear toward it')
    arrival_credit_mps: float = option(3.0, 'value of each second of the horizon left after reaching the flag '
                                            '(the top speed: an upper bound)', unit='m/s', low=0.0, high=10.0)
    acceleration_mps2: float = option(5.5, "the car's acceleration, for the speed it still has to gain at the "
                                           "horizon's end (the racecar: 0 to 3 m/s in about 0.55 s)",
                                      unit='m/s^2', low=0.1, high=100.0)
    next_flag_grid: int = option(8, 'the next flag is valued as the mean over an n x n grid of virtual flags '
                                    'spread evenly over the region flags are drawn from (0: not valued)', low=0,
                                 high=64)
    seed: int = option(0, 'seed of the search\'s own random stream (with the episode\'s first flag)', low=0,
                       high=2**32 - 1)

    def __post_init__(self) -> None:
        check_options(self)

    @property
    def warm_starts(self) -> int:
        """The most rollouts the warm starts take (fewer when the previous step left fewer elites)."""
        return (self.previous_elites + int(self.to_warm_start) + int(self.policy_warm_start)
                + 2 * int(self.pursuit_warm_starts))


@dataclass
class Sequence:
    """An action sequence, shape (h, 2), and what its rollout in the simulator was worth [m]."""

    actions: np.ndarray
    value: float
    source: str
    arrived_step: Optional[int] = None          # steps until the flag was reached (1 = by the first action)


@dataclass
class _Step:
    """What every rollout of one control step shares: the real state, the flag, the horizon, the rules."""

    goal: np.ndarray
    distance: float                 # d_0: the real car's distance to the flag [m]
    steps: int                      # h: control steps each rollout covers
    ends_episode: bool              # the horizon reaches the episode's last step
    goal_radius: float
    step_s: float
    low: np.ndarray                 # action bounds
    high: np.ndarray


@dataclass
class SearchStats:
    """What the search spent on the last step."""

    rollouts: int = 0
    sim_steps: int = 0              # control steps simulated (shadow_continuation), the cost that dominates
    cpu_s: float = 0.0
    winner: str = ''
    value: float = math.nan
    by_source: dict[str, float] = field(default_factory=dict)   # best value of each source this step


class SearchController:
    """The exact-simulator search as a ``coto_sim.rollout.Controller`` (see the module docstring).

    ``planner``: a ``coto_planner.to_controller.TOController`` (for the TO warm start; its config also gives the
    car's geometry for the way-to-go estimate), or None. ``policy``: anything with ``mode_actions`` or
    ``act(obs, deterministic=True)`` (``coto_learner.policy.BetaPolicy``), or None. A warm start whose
    controller is missing is skipped and its rollout goes to the perturbations.
    """

    def __init__(self, config: Optional[SearchConfig] = None, planner: Any = None, policy: Any = None) -> None:
        self.config = config or SearchConfig()
        self.planner = planner
        self.policy = policy
        self.last_stats = SearchStats()
        self._elites: list[Sequence] = []
        self._rng = np.random.default_rng(self.config.seed)
        self._episode: dict[str, float] = {}
        self._geometry = _car_geometry(planner)
        self._virtual_flags = np.empty((0, 2))

    # ------------------------------------------------------------------ Controller protocol
    def reset(self, env: Any) -> None:
        if self.planner is not None:
            self.planner.reset(env)
        self._elites = []
        # The episode's own stream: a function of the seed and the first flag (known to any controller), so an
        # episode gives the same result whichever episodes ran before it.
        entropy = np.frombuffer(np.asarray(env.goal, dtype=np.float64).tobytes(), dtype=np.uint32)
        self._rng = np.random.default_rng(np.random.SeedSequence([self.config.seed, *entropy.tolist()]))
        self._episode = {'cpu_s': 0.0, 'steps': 0, 'rollouts': 0, 'sim_steps': 0}
        start = env.car_state()     # flags are drawn around the start (the env's rules, not its random stream)
        self._virtual_flags = virtual_flags(env.config, (start.x, start.y), self.config.next_flag_grid)

    def act(self, env: Any, observation: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        started = time.process_time()
        step = self._step_context(env)
        stats = SearchStats()
        evaluated: list[Sequence] = []

        def keep(sequence: Optional[Sequence]) -> None:
            if sequence is not None:
                evaluated.append(sequence)
                best = stats.by_source.get(sequence.source, -math.inf)
                stats.by_source[sequence.source] = max(best, sequence.value)

        for previous in self._elites[:self.config.previous_elites]:
            keep(self._evaluate(env, step, _shifted(previous.actions, step.steps), 'previous', stats))
        if self.config.to_warm_start and self.planner is not None:
            keep(self._to_rollout(env, observation, step, stats))
        if self.config.policy_warm_start and self.policy is not None:
            keep(self._policy_rollout(env, observation, step, stats))
        if self.config.pursuit_warm_starts:
            for direction in (1.0, -1.0):
                keep(self._pursuit_rollout(env, observation, step, direction, stats))
        if not evaluated:       # nothing to start from: a straight run at the car's current steering
            still = np.clip([0.0, env.car_state().steering_angle], step.low, step.high)
            keep(self._evaluate(env, step, np.tile(still, (step.steps, 1)), 'perturbed', stats))

        left = self.config.samples - stats.rollouts
        for round_index, count in enumerate(_split(max(left, 0), self.config.rounds)):
            scale = self.config.noise_decay ** round_index
            elites = _best(evaluated, self.config.elites)
            for j in range(count):
                parent = elites[j % len(elites)]
                keep(self._evaluate(env, step, self._perturb(parent.actions, step, scale), 'perturbed', stats))

        self._elites = _best(evaluated, max(self.config.elites, self.config.previous_elites))
        best = self._elites[0]
        stats.winner, stats.value = best.source, best.value
        stats.cpu_s = time.process_time() - started
        self.last_stats = stats
        self._episode['cpu_s'] += stats.cpu_s
        self._episode['steps'] += 1
        self._episode['rollouts'] += stats.rollouts
        self._episode['sim_steps'] += stats.sim_steps
        info: dict[str, Any] = {'search_value_m': best.value, 'search_rollouts': stats.rollouts,
                                'search_sim_steps': stats.sim_steps, 'search_cpu_s': stats.cpu_s}
        for source in SOURCES:
            info[f'search_won_{source}'] = best.source == source
        return best.actions[0].copy(), info

    def episode_info(self) -> dict[str, float]:
        steps = max(self._episode.get('steps', 0), 1)
        return {'search_cpu_s_per_step': self._episode.get('cpu_s', 0.0) / steps,
                'search_rollouts_per_step': self._episode.get('rollouts', 0) / steps,
                'search_sim_steps_per_step': self._episode.get('sim_steps', 0) / steps}

    # ------------------------------------------------------------------ one step's pieces
    def _step_context(self, env: Any) -> _Step:
        config = env.config
        left = int(config.episode_steps) - int(env.episode_step)
        steps = max(1, min(self.config.horizon_steps, left))
        return _Step(goal=np.asarray(env.goal, dtype=np.float64), distance=float(env.distance_to_goal),
                     steps=steps, ends_episode=steps >= left, goal_radius=float(config.goal_radius),
                     step_s=float(config.control_dt), low=np.asarray(env.action_space.low, dtype=np.float64),
                     high=np.asarray(env.action_space.high, dtype=np.float64))

    def _evaluate(self, env: Any, step: _Step, actions: np.ndarray, source: str, stats: SearchStats) -> Sequence:
        """The open-loop ``actions`` (h, 2, within the bounds) rolled out in the simulator from the real state."""
        simulated = 1

        def next_action(k: int, state: Any, _observation: np.ndarray) -> Optional[np.ndarray]:
            nonlocal simulated
            if _arrived(state, step):
                return None
            simulated += 1
            return actions[k + 1]
        path, last = env.shadow_continuation(actions[0], next_action, step.steps - 1)
        stats.rollouts += 1
        stats.sim_steps += simulated
        value, arrived_step = self._value(path, last, step)
        return Sequence(actions, value, source, arrived_step)

    def _to_rollout(self, env: Any, observation: np.ndarray, step: _Step, stats: SearchStats) -> Sequence:
        """This step's TO action, then the TO re-solving from every simulated state (its warm start restored)."""
        from coto_planner.to_controller import plan_to_action

        planner = self.planner
        first, _info = planner.act(env, observation)
        optimizer, config = planner.optimizer, planner.config
        memory = optimizer.warm_start_memory()

        def follow_to(k: int, state: Any, _observation: np.ndarray) -> Optional[np.ndarray]:
            if _arrived(state, step):
                return None
            return plan_to_action(optimizer.solve(state, step.goal), state.steering_angle, config)
        try:
            return self._closed_loop(env, step, first, follow_to, 'to', stats)
        finally:
            optimizer.restore_warm_start_memory(memory)

    def _policy_rollout(self, env: Any, observation: np.ndarray, step: _Step, stats: SearchStats) -> Sequence:
        """The policy's deterministic action, from the real observation and then from every simulated one."""
        from coto_arbiter.in_process import mode_actions

        def follow_policy(k: int, state: Any, simulated: np.ndarray) -> Optional[np.ndarray]:
            return None if _arrived(state, step) else mode_actions(self.policy, simulated)[0]
        return self._closed_loop(env, step, mode_actions(self.policy, observation)[0], follow_policy, 'policy',
                                 stats)

    def _pursuit_rollout(self, env: Any, observation: np.ndarray, step: _Step, direction: float,
                         stats: SearchStats) -> Sequence:
        """Full speed forward (``direction`` +1) steering by the heading error, or in reverse (-1) steering the rear
        toward the flag: the two plain ways to a flag, always on the table whatever the elites drifted to."""
        def pursue(simulated: np.ndarray) -> np.ndarray:
            error = simulated[1] if direction > 0 else -math.remainder(simulated[1] - math.pi, 2.0 * math.pi)
            return np.array([direction * step.high[0], np.clip(error, step.low[1], step.high[1])])

        def follow(k: int, state: Any, simulated: np.ndarray) -> Optional[np.ndarray]:
            return None if _arrived(state, step) else pursue(simulated)
        return self._closed_loop(env, step, pursue(observation), follow, 'pursuit', stats)

    def _closed_loop(self, env: Any, step: _Step, first: np.ndarray,
                     next_action: Callable[[int, Any, np.ndarray], Optional[np.ndarray]], source: str,
                     stats: SearchStats) -> Sequence:
        """A controller's closed loop in the simulator, recorded as the sequence it executed (past an arrival the
        last command is repeated) and valued."""
        executed = [env.validate_action(first)]

        def recorded(k: int, state: Any, observation: np.ndarray) -> Optional[np.ndarray]:
            command = next_action(k, state, observation)
            if command is None:
                return None
            executed.append(env.validate_action(command))
            return executed[-1]
        path, last = env.shadow_continuation(executed[0], recorded, step.steps - 1)
        stats.rollouts += 1
        stats.sim_steps += len(executed)
        actions = np.vstack(executed + [executed[-1]] * (step.steps - len(executed)))
        value, arrived_step = self._value(path, last, step)
        return Sequence(actions, value, source, arrived_step)

    def _value(self, path: np.ndarray, last: Any, step: _Step) -> tuple[float, Optional[int]]:
        """Progress toward the current flag over the horizon plus the terminal term (module docstring) [m]."""
        distances = np.hypot(path[:, 0] - step.goal[0], path[:, 1] - step.goal[1])
        inside = np.flatnonzero(distances <= step.goal_radius)
        if inside.size:
            k = int(inside[0])      # row k is the position after k + 1 control steps
            left_s = (step.steps - (k + 1)) * step.step_s
            # Every rollout stops where it arrives, so its last state is the arrival state.
            return float(step.distance - distances[k] + self._after_arrival(last, left_s, step)), k + 1
        if step.ends_episode:
            return float(step.distance - distances[-1]), None
        return float(step.distance - step.goal_radius - self._way_to_go(last, step)
                     - self._speed_deficit(last, step) - self._approach_loss(last, step)), None

    def _after_arrival(self, arrival: Any, left_s: float, step: _Step) -> float:
        """What the ``left_s`` seconds after reaching the flag are worth: ``arrival_credit_mps`` per second, less
        the expected loss toward the next flag from the arrival state (the car turning and gaining speed toward
        a virtual flag); when the horizon reaches the episode's end, the progress the ramp model gives in the
        time left instead, less the turn's excess as far as that time allows."""
        credit = self.config.arrival_credit_mps * left_s
        if not self._virtual_flags.size:
            return credit
        position, velocity = np.array([arrival.x, arrival.y]), np.array([arrival.vx, arrival.vy])
        excess, closing = self._next_flag_terms(position, arrival.yaw, velocity, step)
        v_max, a = float(step.high[0]), self.config.acceleration_mps2
        if not step.ends_episode:
            return credit - float(np.mean(excess + (v_max - closing) ** 2 / (2.0 * a)))
        ramp = _ramp_progress(closing, left_s, v_max, a)
        return float(np.mean(ramp - np.minimum(excess, v_max * left_s)))

    def _approach_loss(self, state: Any, step: _Step) -> float:
        """The expected next-flag loss of a rollout that has not arrived yet, at its estimated arrival: on the
        flag's edge, at top speed along the line from its end position (forward or in reverse, as it is moving)."""
        if not self._virtual_flags.size:
            return 0.0
        to_goal = step.goal - np.array([state.x, state.y])
        norm = float(np.hypot(*to_goal))
        direction = to_goal / norm if norm > 0 else np.array([math.cos(state.yaw), math.sin(state.yaw)])
        v_max, a = float(step.high[0]), self.config.acceleration_mps2
        reverse = state.vx * math.cos(state.yaw) + state.vy * math.sin(state.yaw) < 0.0
        yaw = math.atan2(direction[1], direction[0]) + (math.pi if reverse else 0.0)
        position = step.goal - step.goal_radius * direction
        excess, closing = self._next_flag_terms(position, yaw, v_max * direction, step)
        return float(np.mean(excess + (v_max - closing) ** 2 / (2.0 * a)))

    def _next_flag_terms(self, position: np.ndarray, yaw: float, velocity: np.ndarray,
                         step: _Step) -> tuple[np.ndarray, np.ndarray]:
        """For every virtual flag: the turn-then-straight way's excess over the straight distance to its edge
        [m], and the car's closing speed toward it, clipped to the speed bound [m/s]."""
        wheelbase, rear_axle_to_com, max_steering = self._geometry
        flags = self._virtual_flags
        offsets = flags - position
        distances = np.hypot(offsets[:, 0], offsets[:, 1])
        way = way_to_go_lengths(position, yaw, flags, wheelbase=wheelbase, rear_axle_to_com=rear_axle_to_com,
                                max_steering=max_steering, goal_radius=step.goal_radius)
        excess = np.maximum(way - np.maximum(distances - step.goal_radius, 0.0), 0.0)
        with np.errstate(invalid='ignore', divide='ignore'):
            closing = np.where(distances > 0, offsets @ velocity / distances, 0.0)
        v_max = float(step.high[0])
        return excess, np.clip(closing, -v_max, v_max)

    def _way_to_go(self, state: Any, step: _Step) -> float:
        """Length of the turn-then-straight way from ``state`` to the flag's edge, steering taken as instant [m]."""
        wheelbase, rear_axle_to_com, max_steering = self._geometry
        return float(way_to_go_lengths((state.x, state.y), state.yaw, step.goal[None, :], wheelbase=wheelbase,
                                       rear_axle_to_com=rear_axle_to_com, max_steering=max_steering,
                                       goal_radius=step.goal_radius)[0])

    def _speed_deficit(self, state: Any, step: _Step) -> float:
        """``(v_max - u)^2 / (2 a)`` [m] for the closing speed ``u`` toward the flag, in [-v_max, v_max]: what a car
        accelerating at ``a`` from ``u`` loses against one already at top speed toward the flag."""
        v_max = float(step.high[0])
        dx, dy = step.goal[0] - state.x, step.goal[1] - state.y
        norm = math.hypot(dx, dy)
        closing = (state.vx * dx + state.vy * dy) / norm if norm > 0 else v_max
        closing = min(max(closing, -v_max), v_max)
        return (v_max - closing) ** 2 / (2.0 * self.config.acceleration_mps2)

    def _perturb(self, actions: np.ndarray, step: _Step, scale: float) -> np.ndarray:
        """``actions`` plus knot noise (std ``scale`` x the configured noise), clipped to the bounds."""
        h = actions.shape[0]
        knots = np.unique(np.append(np.arange(0, h, self.config.knot_steps), h - 1))
        sigma = scale * np.array([self.config.velocity_noise_mps, self.config.steering_noise_rad])
        noise_at_knots = self._rng.standard_normal((knots.size, 2)) * sigma
        noise = np.column_stack([np.interp(np.arange(h), knots, noise_at_knots[:, i]) for i in range(2)])
        return np.clip(actions + noise, step.low, step.high)


def way_to_go_lengths(position: Any, yaw: float, goals: np.ndarray, *, wheelbase: float, rear_axle_to_com: float,
                      max_steering: float, goal_radius: float) -> np.ndarray:
    """``coto_planner.time_to_goal.turn_then_straight_time`` times the speed, with instant steering, for many goals
    at once: the length [m] of the shortest full-lock arc (either side, forward or in reverse) then straight line
    from the car (centre of mass at ``position``, heading ``yaw``) to within ``goal_radius`` of each goal (M, 2)."""
    goals = np.asarray(goals, dtype=float).reshape(-1, 2)
    x, y = float(position[0]), float(position[1])
    radius = wheelbase / math.tan(max_steering)
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    left_normal = np.array([-math.sin(yaw), math.cos(yaw)])
    rear_axle = np.array([x, y]) - rear_axle_to_com * heading
    best = np.full(goals.shape[0], np.inf)
    for side in (1.0, -1.0):
        to_goal = goals - (rear_axle + side * radius * left_normal)
        distance = np.hypot(to_goal[:, 0], to_goal[:, 1])
        valid = distance >= radius
        safe = np.where(valid, distance, radius)
        bearing = np.arctan2(to_goal[:, 1], to_goal[:, 0])
        offset = np.arcsin(radius / safe)
        tangent = np.sqrt(np.maximum(safe * safe - radius * radius, 0.0))
        for tangent_heading, straight in ((bearing + side * offset, tangent - rear_axle_to_com),
                                          (bearing + math.pi - side * offset, tangent + rear_axle_to_com)):
            line = np.maximum(np.abs(straight) - goal_radius, 0.0)
            for direction in (1.0, -1.0):
                turn = np.mod(side * direction * (tangent_heading - yaw), 2.0 * math.pi)
                best = np.where(valid, np.minimum(best, radius * turn + line), best)
    best[np.hypot(goals[:, 0] - x, goals[:, 1] - y) <= goal_radius] = 0.0
    return best


def virtual_flags(env_config: Any, start: Any, grid: int) -> np.ndarray:
    """``grid`` x ``grid`` points spread evenly over the region CarFlagRun draws flags from around ``start``
    (cell centres of the square; of the ring, equal-area cells in radius and bearing); (0, 2) for ``grid`` 0."""
    if grid <= 0:
        return np.empty((0, 2))
    centres = (np.arange(grid) + 0.5) / grid
    if env_config.goal_region == 'square':
        half = 0.5 * env_config.goal_square_size
        u, v = np.meshgrid(centres, centres)
        points = np.column_stack([(2.0 * u.ravel() - 1.0) * half, (2.0 * v.ravel() - 1.0) * half])
    else:
        low, high = env_config.goal_ring_min_distance ** 2, env_config.goal_ring_max_distance ** 2
        radius, bearing = np.meshgrid(np.sqrt(low + centres * (high - low)), (2.0 * centres - 1.0) * math.pi)
        points = np.column_stack([(radius * np.cos(bearing)).ravel(), (radius * np.sin(bearing)).ravel()])
    return points + np.asarray(start, dtype=float)


def _ramp_progress(closing: np.ndarray, seconds: float, v_max: float, acceleration: float) -> np.ndarray:
    """Distance [m] covered toward a point in ``seconds`` from closing speed ``closing``, accelerating at
    ``acceleration`` up to ``v_max``."""
    to_top = (v_max - closing) / acceleration
    ramp = np.minimum(to_top, seconds)
    return closing * ramp + 0.5 * acceleration * ramp ** 2 + v_max * np.maximum(seconds - to_top, 0.0)


def _arrived(state: Any, step: _Step) -> bool:
    return math.hypot(state.x - step.goal[0], state.y - step.goal[1]) <= step.goal_radius


def _shifted(actions: np.ndarray, steps: int) -> np.ndarray:
    """The sequence one step later: its first action dropped, its last repeated, cut or padded to ``steps``."""
    rest = actions[1:] if actions.shape[0] > 1 else actions
    if rest.shape[0] >= steps:
        return rest[:steps].copy()
    return np.vstack([rest, np.repeat(rest[-1:], steps - rest.shape[0], axis=0)])


def _split(total: int, parts: int) -> list[int]:
    """``total`` rollouts in ``parts`` rounds as equal as can be (earlier rounds get the remainder)."""
    base, extra = divmod(total, parts)
    return [base + (1 if i < extra else 0) for i in range(parts) if base + (1 if i < extra else 0) > 0]


def _best(sequences: list[Sequence], count: int) -> list[Sequence]:
    """The ``count`` best sequences, highest value first (a stable sort: ties keep the order of evaluation)."""
    return sorted(sequences, key=lambda s: -s.value)[:count]


def _car_geometry(planner: Any) -> tuple[float, float, float]:
    """Wheelbase, rear axle to centre of mass and steering bound for the way-to-go estimate: the planner's, or
    PlannerConfig's defaults (the racecar's)."""
    from coto_planner.config import PlannerConfig

    config = planner.config if planner is not None else PlannerConfig()
    return float(config.wheelbase_m), float(config.rear_axle_to_com_m), float(config.max_steering_rad)
