"""Make the source checkout importable without a colcon build (the repository's root conftest does the same for
every package; this one also covers running pytest from inside this package)."""
import sys
from pathlib import Path

import torch

_SRC = Path(__file__).resolve().parents[2]
for _pkg in ('coto_learner', 'coto_sim'):
    _path = str(_SRC / _pkg)
    if _path not in sys.path:
        sys.path.insert(0, _path)

# Two cores shared by several people: the tiny networks of these tests do not gain from more threads.
torch.set_num_threads(1)
