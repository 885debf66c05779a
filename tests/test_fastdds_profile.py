"""The Fast DDS profile of the test run (tests/fastdds_profile.xml, set by the root conftest) is valid.

Fast DDS ignores a profile it cannot parse - it only prints an error - and the run would then go on with
intra-process delivery between the contexts of a process (the discovery loss the profile exists to avoid).
A participant is created with it in a fresh process, as every test process creates its first one.
"""
from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

pytestmark = pytest.mark.graph

pytest.importorskip('rclpy')

PROFILE = Path(__file__).resolve().parent / 'fastdds_profile.xml'
NAMESPACE = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def test_the_conftest_points_fast_dds_at_the_profile():
    assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(PROFILE)


def test_intra_process_delivery_is_off():
    setting = ElementTree.parse(PROFILE).getroot().find(f'{NAMESPACE}library_settings/{NAMESPACE}intraprocess_delivery')
    assert setting is not None and setting.text == 'OFF'


def test_fast_dds_parses_the_profile_without_error():
    script = ('import rclpy\n'
              'rclpy.init()\n'
              "node = rclpy.create_node('fastdds_profile_check')\n"
              'node.destroy_node()\n'
              'rclpy.shutdown()\n')
    result = subprocess.run([sys.executable, '-c', script], env=dict(os.environ), capture_output=True, text=True,
                            timeout=120)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    assert 'XMLPARSER' not in output and 'Error parsing' not in output, output
