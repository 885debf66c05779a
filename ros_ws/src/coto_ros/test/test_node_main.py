"""coto_ros.node_main: what every serving node's main() does after start-up."""

import subprocess
import sys
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]

FREEZE_THEN_COLLECT = '''
import gc, weakref
import numpy  # a start-up import, as the nodes have (torch, CasADi, PyBullet)
from coto_ros.node_main import freeze_start_up_objects
freeze_start_up_objects()
frozen = gc.get_freeze_count()

class Node:
    pass
a, b = Node(), Node()
a.other, b.other = b, a          # a reference cycle made after start-up, then dropped
alive = weakref.ref(a)
del a, b
gc.collect()
print(frozen, alive() is None)
'''


def test_start_up_objects_are_frozen_and_what_comes_after_is_still_collected():
    # A fresh interpreter: freezing is process-wide, and this test process must keep its collector as it is.
    result = subprocess.run([sys.executable, '-c', FREEZE_THEN_COLLECT], capture_output=True, text=True,
                            timeout=60, cwd=PACKAGE_ROOT, check=True)
    frozen, collected = result.stdout.split()
    assert int(frozen) > 1000, 'start-up objects were not frozen'
    assert collected == 'True', 'a cycle made after start-up leaked'
