"""Kinematic bicycle model of the MIT racecar used by the trajectory optimizer.

Generalised coordinates (the paper's q): ``q = [x, y, theta, delta]`` where ``(x, y)`` is the chassis
centre of mass in the world (odom) frame [m], ``theta`` the yaw [rad] and ``delta`` the front-wheel
steering angle [rad]. Inputs: ``u = [v, omega]`` with ``v`` the rolling speed of the driven rear axle
[m/s] (what CarFlagRun's velocity action commands through the differential) and ``omega`` the steering
rate [rad/s].

No slip / no skid (Pfaffian form ``A(q) q_dot = 0`` plus the rolling constraint that defines ``v``):

* rear wheels do not skid sideways:     ``-x_dot sin(theta) + y_dot cos(theta) - a theta_dot = 0``
* front wheels do not skid sideways:    ``-(x_dot - b theta_dot sin(theta)) sin(theta + delta)
  + (y_dot + b theta_dot cos(theta)) cos(theta + delta) = 0``
* the rear axle rolls at ``v``:           ``x_dot cos(theta) + y_dot sin(theta) = v``

with ``a`` the distance from the rear axle to the centre of mass and ``b = L - a`` from the centre of mass
to the front axle (``L`` the wheelbase). Solving these for ``q_dot`` gives the kinematic bicycle referred to
the centre of mass::

    theta_dot = v tan(delta) / L
    x_dot     = v cos(theta) - a theta_dot sin(theta)
    y_dot     = v sin(theta) + a theta_dot cos(theta)
    delta_dot = omega

Backward Euler, ``q[k+1] = q[k] + h f(q[k+1], u[k])``, is implicit in general, but this model is
triangular: ``delta_dot`` depends on the input only, ``theta_dot`` on ``delta`` only and ``(x_dot, y_dot)``
on ``(theta, delta)`` only. Solving the components in the order delta, theta, (x, y) gives the *exact*
backward-Euler step in closed form, ``q[k+1] = F(q[k], u[k])`` (``backward_euler_step``). That explicit
gap-closing form is what lets fatrop exploit the optimal-control structure, and it is the same discrete
model as writing the implicit collocation residual.

Geometry of ``racecar_differential.urdf``: the chassis frame sits on the rear axle, the steering hinges are
0.325 m ahead of it (the wheelbase) and the chassis inertial origin (PyBullet's base position) is 0.2 m
ahead of the rear axle.
"""

from __future__ import annotations

import math
from typing import Union

import casadi as ca
import numpy as np

#: Wheelbase of the racecar, rear axle to steering hinges [m].
RACECAR_WHEELBASE_M = 0.325
#: Distance from the rear axle to the chassis centre of mass [m].
RACECAR_REAR_AXLE_TO_COM_M = 0.2

STATE_SIZE = 4
CONTROL_SIZE = 2
X, Y, THETA, DELTA = range(STATE_SIZE)
VELOCITY, STEERING_RATE = range(CONTROL_SIZE)

Symbolic = Union[ca.SX, ca.MX]


def state_derivative(q: Symbolic, u: Symbolic, wheelbase: float, rear_axle_to_com: float) -> Symbolic:
    """Continuous-time ``q_dot = f(q, u)`` of the no-slip/no-skid kinematic bicycle (CasADi)."""
    theta, delta = q[THETA], q[DELTA]
    v, omega = u[VELOCITY], u[STEERING_RATE]
    theta_dot = v * ca.tan(delta) / wheelbase
    return ca.vertcat(
        v * ca.cos(theta) - rear_axle_to_com * theta_dot * ca.sin(theta),
        v * ca.sin(theta) + rear_axle_to_com * theta_dot * ca.cos(theta),
        theta_dot,
        omega,
    )


def backward_euler_step(q: Symbolic, u: Symbolic, h: float, wheelbase: float,
                        rear_axle_to_com: float) -> Symbolic:
    """Closed-form solution ``q[k+1]`` of ``q[k+1] = q[k] + h f(q[k+1], u)`` (CasADi).

    Solved component by component in the model's triangular order (delta, theta, then x and y), so it
    is exactly the backward-Euler collocation constraint, written explicitly.
    """
    v, omega = u[VELOCITY], u[STEERING_RATE]
    delta_next = q[DELTA] + h * omega
    theta_dot = v * ca.tan(delta_next) / wheelbase
    theta_next = q[THETA] + h * theta_dot
    x_next = q[X] + h * (v * ca.cos(theta_next) - rear_axle_to_com * theta_dot * ca.sin(theta_next))
    y_next = q[Y] + h * (v * ca.sin(theta_next) + rear_axle_to_com * theta_dot * ca.cos(theta_next))
    return ca.vertcat(x_next, y_next, theta_next, delta_next)


def backward_euler_step_numpy(q: np.ndarray, u: np.ndarray, h: float, wheelbase: float,
                              rear_axle_to_com: float) -> np.ndarray:
    """NumPy twin of :func:`backward_euler_step`, for shifting plans without a CasADi call."""
    v, omega = float(u[VELOCITY]), float(u[STEERING_RATE])
    delta_next = q[DELTA] + h * omega
    theta_dot = v * math.tan(delta_next) / wheelbase
    theta_next = q[THETA] + h * theta_dot
    return np.array([
        q[X] + h * (v * math.cos(theta_next) - rear_axle_to_com * theta_dot * math.sin(theta_next)),
        q[Y] + h * (v * math.sin(theta_next) + rear_axle_to_com * theta_dot * math.cos(theta_next)),
        theta_next,
        delta_next,
    ])


def nonholonomic_residuals(q: np.ndarray, q_dot: np.ndarray, v: float, wheelbase: float,
                           rear_axle_to_com: float) -> np.ndarray:
    """Residuals of the three wheel constraints (rear no-skid, front no-skid, rear rolling at ``v``).

    All three are zero for a motion the model allows; used to check a plan against the paper's
    constraints independently of how the optimizer wrote its dynamics.
    """
    theta, delta = q[THETA], q[DELTA]
    x_dot, y_dot, theta_dot = q_dot[X], q_dot[Y], q_dot[THETA]
    a = rear_axle_to_com
    b = wheelbase - a
    rear_no_skid = -x_dot * math.sin(theta) + y_dot * math.cos(theta) - a * theta_dot
    front_no_skid = (-(x_dot - b * theta_dot * math.sin(theta)) * math.sin(theta + delta)
                     + (y_dot + b * theta_dot * math.cos(theta)) * math.cos(theta + delta))
    rear_rolling = x_dot * math.cos(theta) + y_dot * math.sin(theta) - v
    return np.array([rear_no_skid, front_no_skid, rear_rolling])


def minimum_turning_radius(wheelbase: float, max_steering: float) -> float:
    """Radius of the tightest circle the rear axle can drive [m] (steering at its limit)."""
    return wheelbase / math.tan(max_steering)
