"""Make the source checkout importable without a colcon build: this package and the one it builds on."""
import sys
from pathlib import Path

_SRC = Path(__file__).resolve().parents[2]
for package in ('coto_planner', 'coto_sim'):
    path = str(_SRC / package)
    if path not in sys.path:
        sys.path.insert(0, path)
