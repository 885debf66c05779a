"""coto_ros.executors: every node's ``executor`` parameter names the executor it spins on."""
import dataclasses

import pytest

rclpy = pytest.importorskip('rclpy')

from coto_config.options import check_options  # noqa: E402
from coto_ros.executors import EXECUTORS, executor_option, make_executor  # noqa: E402

pytestmark = pytest.mark.graph


@dataclasses.dataclass(frozen=True)
class _Config:
    executor: str = executor_option('single')

    def __post_init__(self) -> None:
        check_options(self)


@pytest.mark.parametrize('kind, expected', [('single', 'single'), ('events', 'events'), ('auto', 'events')])
def test_each_kind_builds_the_executor_it_names(kind, expected):
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        executor, name = make_executor(kind, context)
        assert name == expected
        assert type(executor).__name__ == {'single': 'SingleThreadedExecutor', 'events': 'EventsExecutor'}[name]
        executor.shutdown()
    finally:
        rclpy.shutdown(context=context)


def test_an_unknown_kind_is_refused_in_the_configuration_and_by_the_factory():
    assert EXECUTORS == ('auto', 'events', 'single')
    with pytest.raises(ValueError, match='executor'):
        _Config(executor='multi')
    with pytest.raises(ValueError, match="executor must be one of auto, events, single, got 'multi'"):
        make_executor('multi')
