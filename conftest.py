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
# A domain of our own per test run (0..101 are valid with Fast DDS on Linux; 0 is everyone's default).
if 'COTO_TEST_DOMAIN_ID' in os.environ:
    os.environ['ROS_DOMAIN_ID'] = os.environ['COTO_TEST_DOMAIN_ID']
else:
    os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 100)
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='coto-test-roslog-'))
os.environ.setdefault('MPLBACKEND', 'Agg')

# Source checkouts import the package cores without a colcon build.
for package_dir in sorted((REPO_ROOT / 'ros_ws' / 'src').glob('*/setup.py')):
    if str(package_dir.parent) not in sys.path:
        sys.path.insert(0, str(package_dir.parent))
