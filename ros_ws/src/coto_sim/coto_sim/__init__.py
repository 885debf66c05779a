"""coto_sim: the CarFlagRun environment of CoTO-PPO (pure core, no rclpy) and its ROS 2 node.

Importing the package registers ``CarFlagRun-v0`` with Gymnasium (by entry-point string: PyBullet is
loaded only when an environment is made). Public API::

    from coto_sim import CarFlagRunEnv, CarFlagRunConfig, CarState, ShadowOutcome   # car_flag_run
    from coto_sim.rollout import Controller, EpisodeResult, run_episodes, evaluation_seeds
    from coto_config.loading import load_dataclass
"""

from gymnasium.envs.registration import register, registry

ENV_ID = 'CarFlagRun-v0'

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point='coto_sim.car_flag_run:CarFlagRunEnv')


def __getattr__(name):
    # Lazy re-exports: `import coto_sim` stays cheap (no PyBullet) until the env classes are used.
    if name in ('CarFlagRunEnv', 'CarFlagRunConfig', 'CarState', 'ShadowOutcome', 'observation_from_state',
                'wrap_angle'):
        from . import car_flag_run
        return getattr(car_flag_run, name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


__all__ = ['ENV_ID', 'CarFlagRunEnv', 'CarFlagRunConfig', 'CarState', 'ShadowOutcome', 'observation_from_state',
           'wrap_angle']
