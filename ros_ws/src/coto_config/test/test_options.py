"""coto_config.options: the option metadata, its checks and the command-line flags built from it (no ROS)."""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

import pytest

from coto_config.options import (add_arguments, changes_from_arguments, check_arguments, check_options,
                                    check_value, describe, flatten_parameters, option, option_fields, option_of,
                                    refuse_unknown_names)


@dataclass(frozen=True)
class WatchdogConfig:
    timeout_s: float = option(0.2, 'brake when no command arrived for this long', unit='s', low=0.01, high=10.0,
                              runtime=True)
    limit: int = option(16, 'candidates per request', low=1, high=100)
    region: str = option('square', 'where flags are drawn', choices=('square', 'ring'))
    frame: str = option('odom', 'fixed frame [m]', unit='m')
    bounds: list = option([-3.0, 3.0], 'action bounds')
    enabled: bool = option(True, 'on or off')

    def __post_init__(self) -> None:
        check_options(self)


def test_every_option_carries_its_metadata_and_the_unit_joins_the_description_once():
    specs = {spec.name: spec for spec in option_fields(WatchdogConfig)}
    assert list(specs) == ['timeout_s', 'limit', 'region', 'frame', 'bounds', 'enabled']
    timeout = option_of(specs['timeout_s'])
    assert (timeout.unit, timeout.low, timeout.high, timeout.runtime) == ('s', 0.01, 10.0, True)
    assert describe(specs['timeout_s']) == 'brake when no command arrived for this long [s]'
    assert describe(specs['frame']) == 'fixed frame [m]'          # already says it: not twice
    assert option_of(specs['region']).choices == ('square', 'ring')


def test_a_list_default_is_not_shared_between_instances():
    first, second = WatchdogConfig(), WatchdogConfig()
    first.bounds.append(9.0)
    assert second.bounds == [-3.0, 3.0]


def test_out_of_range_wrong_type_and_unknown_choice_are_refused_by_name():
    with pytest.raises(ValueError, match=r'WatchdogConfig\.timeout_s must be in \[0\.01, 10\.0\], got 20\.0'):
        WatchdogConfig(timeout_s=20.0)
    with pytest.raises(ValueError, match=r'WatchdogConfig\.limit must be int, got 2\.5'):
        WatchdogConfig(limit=2.5)
    with pytest.raises(ValueError, match=r'WatchdogConfig\.enabled must be bool, got 1'):
        WatchdogConfig(enabled=1)
    with pytest.raises(ValueError, match=r"WatchdogConfig\.region must be one of square, ring, got 'disc'"):
        WatchdogConfig(region='disc')
    with pytest.raises(ValueError, match='must be in'):
        WatchdogConfig(timeout_s=float('nan'))


def test_an_int_where_a_float_is_expected_becomes_a_float():
    assert WatchdogConfig(timeout_s=1).timeout_s == 1.0 and type(WatchdogConfig(timeout_s=1).timeout_s) is float
    spec = next(s for s in dataclasses.fields(WatchdogConfig) if s.name == 'timeout_s')
    assert type(check_value('W', spec, 2)) is float


def test_a_one_sided_range_bounds_one_side_and_none_means_not_given():
    @dataclass
    class Run:
        steps: int = option(None, 'total steps', low=1, kind=int)

        def __post_init__(self) -> None:
            check_options(self)

    assert Run().steps is None and Run(steps=10**15).steps == 10**15
    with pytest.raises(ValueError, match=r'Run\.steps must be >= 1, got 0'):
        Run(steps=0)
    with pytest.raises(ValueError, match=r'Run\.steps must be int'):
        Run(steps='ten')
    with pytest.raises(ValueError, match='give its kind'):
        option(None, 'no type to go by')


def test_unknown_names_are_refused_in_one_line_with_the_closest_valid_one():
    with pytest.raises(ValueError) as refused:
        refuse_unknown_names("node 'sim'", ['timeout', 'zzz'], ['timeout_s', 'limit'])
    assert str(refused.value) == "node 'sim' has no parameter 'timeout' (did you mean 'timeout_s'?), 'zzz'"
    refuse_unknown_names("node 'sim'", ['limit'], ['timeout_s', 'limit'])     # all known: nothing raised


def test_a_nested_params_mapping_is_flattened_as_ros_names_it():
    assert flatten_parameters({'seed': 0, 'env': {'physics_dt': 0.01, 'deep': {'x': 1}}}) == \
        {'seed': 0, 'env.physics_dt': 0.01, 'env.deep.x': 1}


def test_flags_take_type_help_and_choices_from_the_metadata_and_default_to_not_given():
    parser = argparse.ArgumentParser()
    flags = {'timeout_s': ('--watchdog-timeout', 'SECONDS'), 'region': ('--region', None)}
    add_arguments(parser, WatchdogConfig, flags, dest_prefix='w_')
    help_text = ' '.join(parser.format_help().split())
    assert 'brake when no command arrived for this long [s]; in [0.01, 10.0] (default: 0.2)' in help_text
    assert '--region {square,ring}' in help_text
    given = parser.parse_args(['--watchdog-timeout', '0.5'])
    assert given.w_timeout_s == 0.5 and given.w_region is None
    changes = changes_from_arguments(given, flags, dest_prefix='w_')
    assert changes == {'timeout_s': 0.5}
    assert dataclasses.replace(WatchdogConfig(), **changes).timeout_s == 0.5
    with pytest.raises(SystemExit):
        parser.parse_args(['--region', 'disc'])
    with pytest.raises(ValueError, match='must be in'):     # the range is the dataclass's to enforce
        dataclasses.replace(WatchdogConfig(), **changes_from_arguments(
            parser.parse_args(['--watchdog-timeout', '99']), flags, dest_prefix='w_'))
    with pytest.raises(ValueError, match=r'^--watchdog-timeout must be in \[0\.01, 10\.0\], got 99\.0$'):
        check_arguments(parser.parse_args(['--watchdog-timeout', '99']), WatchdogConfig, flags, dest_prefix='w_')
    check_arguments(given, WatchdogConfig, flags, dest_prefix='w_')       # in range: nothing raised


def test_a_command_whose_flags_are_its_whole_configuration_gets_the_defaults_and_switches():
    parser = argparse.ArgumentParser()
    flags = {'timeout_s': (('-t', '--timeout'), None), 'region': ('--region', None), 'limit': ('--limit', None)}
    add_arguments(parser, WatchdogConfig, flags, defaults=True)
    assert vars(parser.parse_args([])) == {'timeout_s': 0.2, 'region': 'square', 'limit': 16}
    assert parser.parse_args(['-t', '3']).timeout_s == 3.0

    @dataclass
    class Replay:
        loop: bool = option(False, 'start over at the end')
        always: bool = option(True, 'no way to turn this off with a switch')

    switches = argparse.ArgumentParser()
    add_arguments(switches, Replay, {'loop': (('-l', '--loop'), None)}, defaults=True)
    assert switches.parse_args([]).loop is False and switches.parse_args(['-l']).loop is True
    with pytest.raises(ValueError, match='a switch must default to False'):
        add_arguments(argparse.ArgumentParser(), Replay, {'always': ('--always', None)})


def test_old_names_of_choices_are_taken_and_stand_for_their_choice():
    @dataclass(frozen=True)
    class Mode:
        mode: str = option('coto', 'who drives', choices=('coto', 'to'), aliases={'to-only': 'to'})

        def __post_init__(self):
            check_options(self)

    assert Mode(mode='to-only').mode == 'to'
    with pytest.raises(ValueError, match="Mode.mode must be one of coto, to, got 'cotto' \\(did you mean 'coto'\\?\\)"):
        Mode(mode='cotto')
    parser = argparse.ArgumentParser()
    add_arguments(parser, Mode, {'mode': ('--mode', None)}, required=('mode',))
    assert parser.parse_args(['--mode', 'to-only']).mode == 'to'
    with pytest.raises(SystemExit):
        parser.parse_args([])                          # required
    with pytest.raises(ValueError, match='every alias must name one of its choices'):
        option('a', 'x', choices=('a',), aliases={'b': 'c'})
