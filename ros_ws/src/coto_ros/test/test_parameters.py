"""coto_ros.parameters.declare_config: descriptors from the option metadata, values from the command line, and
run-time changes applied or refused with the reason (on the node itself, and through its parameter service)."""
from __future__ import annotations

import time
from dataclasses import dataclass

import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from coto_config.options import check_options, option, option_fields  # noqa: E402
from coto_ros.parameters import declare_config, descriptor_of, parameter_defaults  # noqa: E402

pytestmark = pytest.mark.graph


@dataclass(frozen=True)
class ToyConfig:
    timeout_s: float = option(0.2, 'brake when no command arrived for this long', unit='s', low=0.01, high=10.0,
                              runtime=True)
    region: str = option('square', 'where flags are drawn', choices=('square', 'ring'), runtime=True)
    depth: int = option(10, 'queue depth', low=1, high=100)
    widths: tuple = option((64, 64), 'layer widths')

    def __post_init__(self) -> None:
        check_options(self)
        if self.region == 'ring' and self.timeout_s > 5.0:
            raise ValueError('a ring needs timeout_s <= 5 s')


class ToyNode(Node):
    """A node configured by ToyConfig; ``refuse_next`` makes its next change fail in the node (a solver that
    cannot be built)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('toy', **kwargs)
        self.applied: list[frozenset[str]] = []
        self.refuse_next = False
        self.config = declare_config(self, ToyConfig, prefix='toy.', on_change=self._apply)

    def _apply(self, config: ToyConfig, changed: frozenset[str]) -> None:
        if self.refuse_next:
            raise ValueError('cannot build that')
        self.config = config
        self.applied.append(changed)


@pytest.fixture
def context():
    context = rclpy.Context()
    rclpy.init(context=context, args=['--ros-args', '-p', 'toy.depth:=20', '-p', 'toy.widths:=[32, 16]'])
    yield context
    rclpy.try_shutdown(context=context)


def test_descriptor_states_description_unit_range_choices_and_read_only():
    specs = {spec.name: spec for spec in option_fields(ToyConfig)}
    timeout = descriptor_of(specs['timeout_s'], description_prefix='Toy: ')
    assert timeout.description == 'Toy: brake when no command arrived for this long [s]'
    assert not timeout.read_only
    assert [(r.from_value, r.to_value) for r in timeout.floating_point_range] == [(0.01, 10.0)]
    depth = descriptor_of(specs['depth'])
    assert depth.read_only and [(r.from_value, r.to_value, r.step) for r in depth.integer_range] == [(1, 100, 1)]
    assert descriptor_of(specs['region']).additional_constraints == 'one of: square, ring'
    assert parameter_defaults(ToyConfig, 'toy.') == {'toy.timeout_s': 0.2, 'toy.region': 'square', 'toy.depth': 10,
                                                     'toy.widths': [64, 64]}


def test_values_come_from_the_command_line_typed_as_the_fields(context):
    node = ToyNode(context=context)
    try:
        assert node.config == ToyConfig(depth=20, widths=(32, 16))
        assert node.describe_parameter('toy.depth').read_only
    finally:
        node.destroy_node()


def test_run_time_changes_are_applied_or_refused_with_the_reason(context):
    node = ToyNode(context=context)
    try:
        assert node.set_parameters([Parameter('toy.timeout_s', value=0.5)])[0].successful
        assert node.config.timeout_s == 0.5 and node.applied == [frozenset({'timeout_s'})]

        read_only = node.set_parameters([Parameter('toy.depth', value=30)])[0]
        assert not read_only.successful and read_only.reason == 'Trying to set a read-only parameter: toy.depth.'
        out_of_range = node.set_parameters([Parameter('toy.timeout_s', value=20.0)])[0]
        assert not out_of_range.successful
        choice = node.set_parameters([Parameter('toy.region', value='disc')])[0]
        assert not choice.successful and "ToyConfig.region must be one of square, ring, got 'disc'" in choice.reason
        cross_field = node.set_parameters_atomically([Parameter('toy.region', value='ring'),
                                                      Parameter('toy.timeout_s', value=8.0)])
        assert not cross_field.successful and cross_field.reason == 'a ring needs timeout_s <= 5 s'
        node.refuse_next = True
        refused = node.set_parameters([Parameter('toy.timeout_s', value=0.7)])[0]
        assert not refused.successful and refused.reason == 'cannot build that'

        # Nothing refused was taken, by the node or as the parameter's value.
        assert node.config == ToyConfig(timeout_s=0.5, depth=20, widths=(32, 16))
        assert node.get_parameter('toy.timeout_s').value == 0.5 and node.get_parameter('toy.depth').value == 20
        assert node.applied == [frozenset({'timeout_s'})]
    finally:
        node.destroy_node()


def test_a_runtime_option_without_on_change_is_a_programming_error(context):
    node = Node('toy_without_callback', context=context)
    try:
        with pytest.raises(TypeError, match='needs the on_change'):
            declare_config(node, ToyConfig)
    finally:
        node.destroy_node()


def test_a_live_node_answers_set_parameters_over_its_service():
    """What ``ros2 param set`` does: the change of a runtime option is applied, that of a read-only one refused
    with the reason, through the node's parameter service from another participant."""
    from rclpy.parameter_client import AsyncParameterClient

    from coto_ros.background_node import BackgroundNode

    server = BackgroundNode('toy_host', '/config_test')
    client = BackgroundNode('toy_client', '/config_test')
    try:
        toy = ToyNode(context=server.context, namespace='/config_test')
        server.executor.add_node(toy)
        parameters = AsyncParameterClient(client.node, '/config_test/toy')
        assert parameters.wait_for_services(timeout_sec=20.0), 'the toy node\'s parameter services never appeared'

        def call(name, value):
            future = parameters.set_parameters([Parameter(name, value=value)])
            deadline = time.monotonic() + 20.0
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            assert future.done(), f'set_parameters({name}) was never answered'
            return future.result().results[0]

        applied = call('toy.timeout_s', 1.5)
        assert applied.successful and toy.config.timeout_s == 1.5
        refused = call('toy.depth', 50)
        assert not refused.successful and 'read-only' in refused.reason and 'toy.depth' in refused.reason
        assert toy.config.depth == 10
        server.executor.remove_node(toy)
        toy.destroy_node()
    finally:
        client.close()
        server.close()
