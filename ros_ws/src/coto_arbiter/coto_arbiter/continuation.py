"""Where the policy would take the car if it kept driving: its deterministic rollout in the planning model.

The look-ahead comparison (``coto_arbiter.arbitration.Comparison``) values each candidate's end state by the
progress a controller promises from there. ``LOOKAHEAD`` asks the TO only, so a policy that is better than the
TO is judged by what the TO would do after it, and loses steps it should win. ``LOOKAHEAD_BEST`` takes the better
of two continuations, the TO's plan and the policy's own rollout: rollout with several base heuristics
(Bertsekas), which under an exact model is never worse than either of them.

The rollout runs in the same kinematic bicycle the TO plans with (``coto_planner.car_model``), with what that
model leaves out and the policy's observation needs: the steering hinge's first-order lag (``steering_lag_s``)
and a bounded acceleration (``ROLLOUT_ACCELERATION_MPS2``, about what the racecar's motors give). The policy
acts on the observation of the model state (``coto_sim.car_flag_run.observation_from_state``) with its mode;
the candidates' rollouts are batched, one policy forward per stage.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

#: The rollout's bound on |dv/dt| [m/s^2]: the racecar reaches 3 m/s from rest in ~0.6 s (5-7 m/s^2 measured).
ROLLOUT_ACCELERATION_MPS2 = 6.0


def mode_actions(policy: Any, observations: np.ndarray) -> np.ndarray:
    """The policy's deterministic actions for a batch of observations, shape (n, 2): ``mode_actions`` where the
    policy has it (``coto_learner.policy.BetaPolicy``, without the log-prob and the critic), else the ``action``
    of ``act(..., deterministic=True)``."""
    observations = np.asarray(observations, dtype=float).reshape(-1, np.shape(observations)[-1])
    if hasattr(policy, 'mode_actions'):
        actions = policy.mode_actions(observations)
    else:
        actions = policy.act(observations, deterministic=True).action
    return np.asarray(actions, dtype=float).reshape(len(observations), 2)


def policy_rollout_paths(policy: Any, states: Sequence[Any], goal: Sequence[float], config: Any) -> np.ndarray:
    """Centre-of-mass paths of the policy's deterministic rollout from each CarState, shape (len, N+1, 2).

    ``config`` is the TO's ``PlannerConfig`` (horizon, step, wheelbase, bounds, steering lag): the rollout covers
    the horizon the TO's plan covers, so the two continuations are valued over the same time.
    """
    from coto_planner.car_model import backward_euler_step_numpy
    from coto_sim.car_flag_run import observation_from_state
    from coto_sim.racecar import CarState

    h, steps = config.step_s, config.horizon_steps
    decay = math.exp(-h / config.steering_lag_s) if config.steering_lag_s > 0 else 0.0
    max_dv = ROLLOUT_ACCELERATION_MPS2 * h
    count = len(states)
    q = np.array([[s.x, s.y, s.yaw, s.steering_angle] for s in states], dtype=float)
    speed = np.array([s.vx * math.cos(s.yaw) + s.vy * math.sin(s.yaw) for s in states])
    current = list(states)
    paths = np.empty((count, steps + 1, 2))
    paths[:, 0] = q[:, :2]
    for k in range(steps):
        actions = mode_actions(policy, np.stack([observation_from_state(s, goal) for s in current]))
        next_current = []
        for i in range(count):
            speed[i] += float(np.clip(actions[i, 0] - speed[i], -max_dv, max_dv))
            steering = actions[i, 1] + (q[i, 3] - actions[i, 1]) * decay
            steering = float(np.clip(steering, -config.max_steering_rad, config.max_steering_rad))
            omega = (steering - q[i, 3]) / h
            q_next = backward_euler_step_numpy(q[i], np.array([speed[i], omega]), h, config.wheelbase_m,
                                               config.rear_axle_to_com_m)
            velocity = (q_next[:2] - q[i, :2]) / h
            next_current.append(CarState(float(q_next[0]), float(q_next[1]), math.remainder(q_next[2], 2 * math.pi),
                                         float(q_next[3]), float(velocity[0]), float(velocity[1]),
                                         float((q_next[2] - q[i, 2]) / h), float(omega)))
            q[i] = q_next
        current = next_current
        paths[:, k + 1] = q[:, :2]
    return paths
