"""``FILE@STEPS``: a policy file and the environment steps it was trained for, as the commands that evaluate a
policy kept outside a training run take it: ``coto never-worse --policy FILE@STEPS`` and ``coto table1 --policy
ALGO=FILE@STEPS``."""
from __future__ import annotations

from pathlib import Path


def parse_file_at_steps(text: str, flag: str, expected: str) -> tuple[Path, int]:
    """``FILE@STEPS`` -> (file, steps); STEPS may group its digits (``1_001_472``, ``1,001,472``). A ValueError
    otherwise, prefixed with ``flag`` (the argument as given, e.g. ``--policy 'x@1'``), saying what was
    ``expected`` when there is no ``FILE@``."""
    file, sep, steps = text.rpartition('@')
    if not sep or not file:
        raise ValueError(f'{flag}: expected {expected}')
    try:
        env_steps = int(steps.replace('_', '').replace(',', ''))
    except ValueError:
        raise ValueError(f'{flag}: STEPS must be an integer, got {steps!r}') from None
    if env_steps < 0:
        raise ValueError(f'{flag}: STEPS must be >= 0')
    if not Path(file).is_file():
        raise ValueError(f'{flag}: no such file {file}')
    return Path(file), env_steps
