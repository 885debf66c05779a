"""Upper bound on the time to reach the goal (the paper's "upper bound on time-to-arrival").

The planner's promise is a worst case: following the trajectory optimizer gets the car to the flag within
some time. We bound that time *under the planning model* (no-slip/no-skid bicycle, |v| <= v_max,
|delta| <= delta_max, |delta_dot| <= omega_max) by exhibiting a feasible manoeuvre and timing it:

1. If the plan itself brings the centre of mass within the goal radius at stage k, the bound is k*dt.
2. Otherwise follow the plan for its whole horizon (N*dt), then, from the terminal state q_N, a
   *turn-then-straight* manoeuvre: stop, steer to full lock (|delta0 - s*delta_max| / omega_max), drive
   the full-lock arc (forward or in reverse) until the heading line passes through the goal (arc length
   R*phi at v_max), stop, straighten (delta_max / omega_max), and drive straight (forward or backward) to
   within the goal radius. The fastest of the 2 sides x 2 arc directions x 2 line crossings is used.
3. The same manoeuvre from the current state (ignoring the plan) is also an upper bound.

The estimate is the smallest of these, so it is a valid upper bound for the model, and it is tight when
the plan arrives within its horizon. Stopping to steer is free in the paper's kinematic model (speed
changes instantly); the real car adds acceleration and steering lag on top, which is why this is an
estimate for the simulated car and a bound for the model.

With an acceleration limit (``PlannerConfig.max_acceleration_mps2 = a > 0``) the model's speed changes by
at most ``a*dt`` per step, so the manoeuvre first brakes from the speed it starts with (the plan's last
speed, or the measured speed) to a stop, driving the model on with the steering held
(:func:`stop_under_acceleration_limit`), and each drive segment of length d, from rest to rest, is timed
``d / v_max + v_max / a`` (an upper bound of the trapezoidal and the triangular speed profile).

Geometry of step 2: at full lock ``s`` (+1 left, -1 right) the rear axle circles the instantaneous centre
``c = r0 + s*R*n(theta0)`` (``R = L / tan(delta_max)``, ``n`` the left normal). The centre of mass lies on
the heading line ``a`` ahead of the rear axle, so it reaches the goal by driving straight once the
heading line through the rear axle passes through the goal, i.e. once the rear axle is at the tangent
point of the circle seen from the goal. That exists when the goal is at least R from ``c``; for a goal on
the left of the heading line the right-hand circle always qualifies (and vice versa), so one of the two
turning directions always gives a finite bound.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from coto_planner.car_model import DELTA, THETA, X, Y, backward_euler_step_numpy, minimum_turning_radius


def stop_under_acceleration_limit(state: Sequence[float], speed: float, *, max_acceleration: float, step_s: float,
                                  wheelbase: float, rear_axle_to_com: float) -> tuple[np.ndarray, float]:
    """Brake the model from ``speed`` to rest at ``max_acceleration``, steering held: (state at rest, time [s]).

    The speed drops by ``max_acceleration * step_s`` per backward-Euler step (the planner's discrete model),
    so the manoeuvre is feasible for the acceleration-limited plan; ``max_acceleration = inf`` stops at once.
    """
    q = np.asarray(state, dtype=float)[:4].copy()
    if not math.isfinite(max_acceleration) or speed == 0.0:
        return q, 0.0
    decrement = max_acceleration * step_s
    elapsed = 0.0
    while abs(speed) > 1e-12:
        speed = math.copysign(max(abs(speed) - decrement, 0.0), speed)
        q = backward_euler_step_numpy(q, np.array([speed, 0.0]), step_s, wheelbase, rear_axle_to_com)
        elapsed += step_s
    return q, elapsed


def turn_then_straight_time(state: Sequence[float], goal_xy: Sequence[float], *, wheelbase: float,
                            rear_axle_to_com: float, max_velocity: float, max_steering: float,
                            max_steering_rate: float, goal_radius: float,
                            max_acceleration: float = math.inf) -> float:
    """Time [s] of the turn-then-straight manoeuvre from ``state`` = [x, y, theta, delta] to the goal,
    starting and ending at rest.

    Returns 0 when the centre of mass is already within ``goal_radius``. With a finite
    ``max_acceleration`` each drive segment adds ``max_velocity / max_acceleration`` (start and stop).
    """
    x, y, theta, delta = (float(state[X]), float(state[Y]), float(state[THETA]), float(state[DELTA]))
    gx, gy = float(goal_xy[0]), float(goal_xy[1])
    if math.hypot(gx - x, gy - y) <= goal_radius:
        return 0.0
    radius = minimum_turning_radius(wheelbase, max_steering)
    heading = np.array([math.cos(theta), math.sin(theta)])
    left_normal = np.array([-math.sin(theta), math.cos(theta)])
    rear_axle = np.array([x, y]) - rear_axle_to_com * heading
    goal = np.array([gx, gy])

    best = math.inf
    for side in (1.0, -1.0):
        centre = rear_axle + side * radius * left_normal
        to_goal = goal - centre
        distance = float(np.hypot(*to_goal))
        if distance < radius:
            continue  # goal inside this turning circle: no tangent line from this side
        # The heading line passes through the goal when cross(e(theta_t), goal - centre) = -side*R: at
        # theta_t = psi + side*asin(R/D) the goal is ahead (drive forward sqrt(D^2-R^2) - a after the arc),
        # at theta_t = psi + pi - side*asin(R/D) it is behind (back up sqrt(D^2-R^2) + a).
        bearing = math.atan2(to_goal[1], to_goal[0])
        offset = math.asin(radius / distance)
        tangent_length = math.sqrt(max(distance * distance - radius * radius, 0.0))
        roots = ((bearing + side * offset, tangent_length - rear_axle_to_com),
                 (bearing + math.pi - side * offset, tangent_length + rear_axle_to_com))
        steering_time = (abs(side * max_steering - delta) + max_steering) / max_steering_rate
        for tangent_heading, straight in roots:
            for direction in (1.0, -1.0):  # the arc may be driven forward or in reverse
                turn_angle = (side * direction * (tangent_heading - theta)) % (2.0 * math.pi)
                arc, line = radius * turn_angle, max(abs(straight) - goal_radius, 0.0)
                driving_time = (arc + line) / max_velocity
                if math.isfinite(max_acceleration):
                    driving_time += (int(arc > 1e-9) + int(line > 0.0)) * max_velocity / max_acceleration
                best = min(best, steering_time + driving_time)
    return best


def plan_arrival_time(path: np.ndarray, goal_xy: Sequence[float], step_s: float,
                      goal_radius: float) -> float | None:
    """k*dt for the first stage k of ``path`` (shape (N+1, 4)) within ``goal_radius``; None if none."""
    distances = np.hypot(path[:, X] - goal_xy[0], path[:, Y] - goal_xy[1])
    inside = np.nonzero(distances <= goal_radius)[0]
    return float(inside[0]) * step_s if inside.size else None
