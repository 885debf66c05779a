"""The PyBullet world of CarFlagRun: ground plane + MIT racecar with working differentials.

:class:`RacecarWorld` owns one physics client (its own, so any number of worlds coexist in one
process) and knows nothing about goals or rewards: it applies a command ``[v, delta]``, advances one
control step, reads the car's state, and saves/restores snapshots. :mod:`coto_sim.car_flag_run` builds
the Gymnasium environment and the shadow simulation on top of it.

Physical model (design.md §1):

* ``racecar/racecar_differential.urdf`` from ``pybullet_data``. Both axles are driven through a
  differential modelled with eight ``JOINT_GEAR`` constraints (as in pybullet's
  ``racecar_differential.py`` example): the ring of each differential (joints ``diff_ring_chassis`` and
  ``diff2_ring_chassis``, indices 8 and 15) is velocity-controlled at ``v / wheel_radius`` rad/s.
* The gear constraints are given an explicit ``erp`` (``gear_constraint_erp``, 0.8). Measured here:
  created as in the example, without one, the gears do not correct their drift, the wheels turn
  5-12 % slower than the ring under load and the car reaches only 88-95 % of the commanded speed
  (0.5-3 m/s, both directions); with any erp in [0.05, 0.8] it is within 2 % at the same cost per step.
* The steering hinges (indices 0 and 2) are position-controlled to ``delta``; positive ``delta``
  turns left (counter-clockwise yaw when driving forward, REP 103).
* ``deterministicOverlappingPairs=1``: without it a save/restore reorders Bullet's pair cache and
  changes the later trajectory; with it a restored world continues bit for bit.
* Every command (both drive motors and both steering motors) is re-issued before every control
  step, because ``restoreState`` restores bodies and contacts but not motor targets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pybullet_data

from coto_sim.quiet_import import import_pybullet

pybullet = import_pybullet()

__all__ = ['RacecarWorld', 'RacecarPhysics', 'CarState']

#: Joints (by URDF name) whose motors implement the command.
STEERING_JOINTS = ('left_steering_hinge_joint', 'right_steering_hinge_joint')
DRIVE_JOINTS = ('diff_ring_chassis', 'diff2_ring_chassis')

#: The eight gear constraints of the two differentials, by child-link name:
#: (link A, link B, gear ratio, auxiliary link or None). The rear differential couples its spider
#: gears to the side gears that carry the rear wheels; the front one couples the front wheels to its
#: side gears through the ring (auxiliary link), which is what makes the differential differential.
GEAR_CONSTRAINTS = (
    ('diff_spiderA', 'diff_sideA', 1.0, None),
    ('diff_spiderB', 'diff_sideB', -1.0, None),
    ('diff_spiderA', 'diff_sideB', -1.0, None),
    ('diff2_spiderA', 'diff2_sideA', 1.0, None),
    ('diff2_spiderA', 'diff2_sideB', -1.0, None),
    ('diff2_spiderB', 'diff2_sideB', -1.0, None),
    ('left_front_wheel', 'diff2_sideA', -1.0, 'diff2_ring'),
    ('right_front_wheel', 'diff2_sideB', -1.0, 'diff2_ring'),
)

GEAR_CONSTRAINT_MAX_FORCE = 10000.0  # N·m; the example's value: gears must never slip by saturation.


@dataclass(frozen=True)
class RacecarPhysics:
    """Physical parameters of the world (a subset of :class:`~coto_sim.car_flag_run.CarFlagRunConfig`)."""

    physics_dt: float = 0.01
    physics_steps_per_control: int = 5
    wheel_radius: float = 0.05
    drive_motor_max_torque: float = 20.0
    steering_motor_max_torque: float = 10.0
    steering_position_gain: float = 0.3
    steering_velocity_gain: float = 1.0
    gear_constraint_erp: float = 0.8
    solver_iterations: int = 50
    gravity: float = 9.81
    settle_duration: float = 0.5


@dataclass(frozen=True)
class CarState:
    """Planar state of the car: chassis COM pose and world-frame velocities, steering angle and rate."""

    x: float               # m
    y: float               # m
    yaw: float             # rad, counter-clockwise from the world x axis, in [-pi, pi]
    steering_angle: float  # rad, positive = left
    vx: float              # m/s, world frame
    vy: float              # m/s, world frame
    yaw_rate: float        # rad/s
    steering_rate: float   # rad/s

    def as_array(self) -> np.ndarray:
        """``[x, y, yaw, steering_angle, vx, vy, yaw_rate, steering_rate]`` as float64."""
        return np.array([self.x, self.y, self.yaw, self.steering_angle, self.vx, self.vy, self.yaw_rate,
                         self.steering_rate], dtype=np.float64)

    @classmethod
    def from_array(cls, values: Sequence[float]) -> 'CarState':
        """Inverse of :meth:`as_array`."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (8,):
            raise ValueError(f'a CarState needs 8 values, got shape {values.shape}')
        return cls(*(float(v) for v in values))

    @property
    def forward_speed(self) -> float:
        """Velocity along the car's heading (body x), m/s."""
        return self.vx * math.cos(self.yaw) + self.vy * math.sin(self.yaw)

    @property
    def lateral_speed(self) -> float:
        """Velocity to the car's left (body y), m/s: non-zero when the tyres slip."""
        return -self.vx * math.sin(self.yaw) + self.vy * math.cos(self.yaw)


class RacecarWorld:
    """One PyBullet physics client with a plane and the racecar, advanced one control step at a time."""

    def __init__(self, physics: RacecarPhysics, gui: bool = False) -> None:
        self.physics = physics
        self.client = pybullet.connect(pybullet.GUI if gui else pybullet.DIRECT)
        if self.client < 0:
            raise RuntimeError('could not connect to PyBullet (a GUI may already be open in this process)')
        self._closed = False
        call = self._call
        call(pybullet.setAdditionalSearchPath, pybullet_data.getDataPath())
        call(pybullet.setPhysicsEngineParameter, fixedTimeStep=physics.physics_dt,
             numSolverIterations=physics.solver_iterations, deterministicOverlappingPairs=1)
        call(pybullet.setGravity, 0.0, 0.0, -physics.gravity)
        self.plane = call(pybullet.loadURDF, 'plane.urdf')
        self.car = call(pybullet.loadURDF, 'racecar/racecar_differential.urdf', [0.0, 0.0, 0.0])
        joint_index = self._joint_indices()
        self.steering_joints = [joint_index[name] for name in STEERING_JOINTS]
        self.drive_joints = [joint_index[name] for name in DRIVE_JOINTS]
        self.num_joints = len(joint_index)
        self._link_index = {call(pybullet.getJointInfo, self.car, j)[12].decode(): j
                            for j in range(self.num_joints)}
        self._place_car_at_origin()
        self._free_all_joints()
        self._add_differential_gears()
        self.settle()

    # ------------------------------------------------------------------ set-up
    def _call(self, function, *args, **kwargs):
        return function(*args, physicsClientId=self.client, **kwargs)

    def _joint_indices(self) -> dict[str, int]:
        count = self._call(pybullet.getNumJoints, self.car)
        return {self._call(pybullet.getJointInfo, self.car, j)[1].decode(): j for j in range(count)}

    def _place_car_at_origin(self) -> None:
        # PyBullet's base frame is the chassis centre of mass (resetBasePositionAndOrientation and
        # getBasePositionAndOrientation both use it), so the COM starts at the origin of the odom frame.
        # 0.05 m: the height at which the car rests on its wheels (settle() removes the last millimetre).
        self._call(pybullet.resetBasePositionAndOrientation, self.car, [0.0, 0.0, 0.05], [0.0, 0.0, 0.0, 1.0])

    def _free_all_joints(self) -> None:
        # URDF revolute joints come with velocity motors braking them; free every joint, the drive and
        # steering motors are set by apply_command.
        for joint in range(self.num_joints):
            self._call(pybullet.setJointMotorControl2, self.car, joint, pybullet.VELOCITY_CONTROL,
                       targetVelocity=0.0, force=0.0)

    def _add_differential_gears(self) -> None:
        for link_a, link_b, ratio, aux in GEAR_CONSTRAINTS:
            constraint = self._call(pybullet.createConstraint, self.car, self._link_index[link_a], self.car,
                                    self._link_index[link_b], jointType=pybullet.JOINT_GEAR,
                                    jointAxis=[0, 1, 0], parentFramePosition=[0, 0, 0],
                                    childFramePosition=[0, 0, 0])
            options = dict(gearRatio=ratio, maxForce=GEAR_CONSTRAINT_MAX_FORCE,
                           erp=self.physics.gear_constraint_erp)
            if aux is not None:
                options['gearAuxLink'] = self._link_index[aux]
            self._call(pybullet.changeConstraint, constraint, **options)

    def settle(self) -> None:
        """Let the freshly placed car come to rest on its wheels with a zero command."""
        steps = round(self.physics.settle_duration / self.physics.physics_dt)
        self.apply_command(0.0, 0.0)
        for _ in range(steps):
            self._call(pybullet.stepSimulation)

    # ------------------------------------------------------------------ control
    def apply_command(self, velocity: float, steering_angle: float) -> None:
        """Set all four motor targets: wheel speed ``velocity / wheel_radius`` and steering angle."""
        wheel_rate = velocity / self.physics.wheel_radius
        torque = self.physics.drive_motor_max_torque
        self._call(pybullet.setJointMotorControlArray, self.car, self.drive_joints, pybullet.VELOCITY_CONTROL,
                   targetVelocities=[wheel_rate, wheel_rate], forces=[torque, torque])
        steer_torque = self.physics.steering_motor_max_torque
        self._call(pybullet.setJointMotorControlArray, self.car, self.steering_joints, pybullet.POSITION_CONTROL,
                   targetPositions=[steering_angle, steering_angle], forces=[steer_torque, steer_torque],
                   positionGains=[self.physics.steering_position_gain] * 2,
                   velocityGains=[self.physics.steering_velocity_gain] * 2)

    def control_step(self, velocity: float, steering_angle: float) -> None:
        """Issue the command and advance one control step (``physics_steps_per_control`` physics steps)."""
        self.apply_command(velocity, steering_angle)
        step = pybullet.stepSimulation
        client = self.client
        for _ in range(self.physics.physics_steps_per_control):
            step(physicsClientId=client)

    # ------------------------------------------------------------------ state
    def read_state(self) -> CarState:
        """Position/yaw of the chassis centre of mass, its world-frame velocities, steering angle/rate."""
        (x, y, _), (qx, qy, qz, qw) = self._call(pybullet.getBasePositionAndOrientation, self.car)
        (vx, vy, _), (_, _, yaw_rate) = self._call(pybullet.getBaseVelocity, self.car)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        left, right = self._call(pybullet.getJointStates, self.car, self.steering_joints)
        # The two hinges track the same target; their mean is the steering angle of the bicycle model.
        return CarState(x=x, y=y, yaw=yaw, steering_angle=0.5 * (left[0] + right[0]), vx=vx, vy=vy,
                           yaw_rate=yaw_rate, steering_rate=0.5 * (left[1] + right[1]))

    def full_physics_state(self) -> np.ndarray:
        """Every dynamic quantity of the car: base pose and twist, then (position, velocity) per joint.

        Used to check bit-for-bit determinism; compare with ``np.array_equal``.
        """
        position, orientation = self._call(pybullet.getBasePositionAndOrientation, self.car)
        linear, angular = self._call(pybullet.getBaseVelocity, self.car)
        joints = self._call(pybullet.getJointStates, self.car, list(range(self.num_joints)))
        values = [*position, *orientation, *linear, *angular]
        for joint_position, joint_velocity, _, _ in joints:
            values.extend((joint_position, joint_velocity))
        return np.asarray(values, dtype=np.float64)

    # ------------------------------------------------------------------ snapshots
    def save(self) -> int:
        """Snapshot bodies and contact manifolds (not motor targets) in memory; costs more than a control step
        (see :mod:`coto_sim.car_flag_run` for how the shadow simulation saves as few as it can)."""
        return self._call(pybullet.saveState)

    def restore(self, state_id: int) -> None:
        """Return to a snapshot (cheap, unlike :meth:`save`). Motor targets are NOT restored: re-issue the command."""
        self._call(pybullet.restoreState, stateId=state_id)

    def remove(self, state_id: int) -> None:
        """Free a snapshot (saved states otherwise accumulate in the physics server)."""
        self._call(pybullet.removeState, state_id)

    # ------------------------------------------------------------------ misc
    def add_goal_marker(self) -> int:
        """A visual-only sphere for the flag (only in rendering modes: it would slow snapshots down)."""
        shape = self._call(pybullet.createVisualShape, pybullet.GEOM_SPHERE, radius=0.1, rgbaColor=[1, 0, 0, 1])
        return self._call(pybullet.createMultiBody, baseMass=0.0, baseVisualShapeIndex=shape,
                          basePosition=[0.0, 0.0, 0.1])

    def move_marker(self, marker: int, x: float, y: float) -> None:
        self._call(pybullet.resetBasePositionAndOrientation, marker, [x, y, 0.1], [0.0, 0.0, 0.0, 1.0])

    def render_rgb(self, width: int = 320, height: int = 240) -> np.ndarray:
        """A chase-camera RGB image (TinyRenderer, no display needed)."""
        state = self.read_state()
        view = self._call(pybullet.computeViewMatrixFromYawPitchRoll, cameraTargetPosition=[state.x, state.y, 0.0],
                          distance=2.5, yaw=math.degrees(state.yaw) - 90.0, pitch=-30.0, roll=0.0, upAxisIndex=2)
        projection = self._call(pybullet.computeProjectionMatrixFOV, fov=60.0, aspect=width / height,
                                nearVal=0.1, farVal=100.0)
        _, _, rgba, _, _ = self._call(pybullet.getCameraImage, width, height, viewMatrix=view,
                                      projectionMatrix=projection, renderer=pybullet.ER_TINY_RENDERER)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                pybullet.disconnect(physicsClientId=self.client)
            except pybullet.error:
                pass  # already disconnected (e.g. the GUI window was closed)

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
