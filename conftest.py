"""Test-session settings shared by every test in the repository.

DDS must never leave the machine, and concurrent test runs must not hear each other: the environment is
fixed here, before any test module imports rclpy, and is inherited by every subprocess a test starts.
"""
import os
import sys
import tempfile
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# ... also in what the tests launch: scripts/launch_graph.sh takes the multi-host opt-in from this variable.
os.environ['COTO_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
# Source checkouts import the package cores without a colcon build.
for package_dir in sorted((REPO_ROOT / 'ros_ws' / 'src').glob('*/setup.py')):
    if str(package_dir.parent) not in sys.path:
        sys.path.insert(0, str(package_dir.parent))

# A domain of our own per test run, one no running graph on this machine uses (coto_ros.domain says why).
from coto_ros.domain import free_domain  # noqa: E402

if 'COTO_TEST_DOMAIN_ID' in os.environ:
    os.environ['ROS_DOMAIN_ID'] = os.environ['COTO_TEST_DOMAIN_ID']
else:
    os.environ['ROS_DOMAIN_ID'] = str(free_domain(os.getpid()))
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='coto-test-roslog-'))
# Tests put several rclpy contexts (DDS participants) in this one process - a probe, fake peers, an in-process
# node - which the graph's own processes never do. Fast DDS then hands discovery and data between them by
# direct calls that count a sample as acknowledged once handed over, even when the receiving participant has not
# matched the sender yet and drops it; nothing ever repeats it (a probe's subscriptions never reached a new
# in-process arbiter). The profile makes them use the transport and its reliable protocol, as processes do.
os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(REPO_ROOT / 'tests' / 'fastdds_profile.xml')
os.environ.setdefault('MPLBACKEND', 'Agg')


def pytest_collection_modifyitems(config, items):
    """Every test is either ``graph`` (it starts ROS nodes, in this process or as processes, or a launched graph:
    its module declares ``pytestmark = pytest.mark.graph``) or ``unit`` (pure: no node, no DDS), marked here, so
    ``-m unit`` and ``-m graph`` select the two tiers (`make check` runs the first; `make test` runs both in one
    pytest run on pytest-xdist workers, every graph test on one worker, one at a time, while the other takes the
    unit tests). tests/test_test_tiers.py keeps the declarations true.

    No test is rerun automatically: a test that fails on a loaded machine has a cause - a wait on a rate, a
    discovery not awaited, a count that depends on when a subscription matched, a timeout sized for an idle
    machine - and a rerun would hide it. Such tests wait on conditions with generous timeouts and assert
    behaviour; rates and latencies are measured in bench/.
    """
    import pytest
    for item in items:
        if item.get_closest_marker('graph') is None:
            item.add_marker(pytest.mark.unit)
        else:
            # Under pytest-xdist (--dist loadgroup) every graph test runs on one worker, one at a time, while
            # the other workers take the unit tests: no two graphs ever share the machine.
            item.add_marker(pytest.mark.xdist_group('graph'))


_RERUN_REASONS: list[tuple[str, str]] = []


def pytest_runtest_logreport(report):
    if report.outcome == 'rerun':
        lines = [line for line in report.longreprtext.splitlines() if line.startswith('E ')]
        _RERUN_REASONS.append((report.nodeid, ' / '.join(line[1:].strip() for line in lines[:3])[:300]))


def pytest_terminal_summary(terminalreporter):
    """Why each rerun test failed the first time, when reruns are asked for on the command line (``--reruns``:
    pytest-rerunfailures names the test, not the reason)."""
    if _RERUN_REASONS:
        terminalreporter.section('why tests were rerun')
        for nodeid, reason in _RERUN_REASONS:
            terminalreporter.write_line(f'{nodeid}: {reason or "(no assertion message)"}')
