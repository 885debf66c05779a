"""PyBullet without its banner: ``import pybullet`` writes "pybullet build time: ..." from C straight to the
process's standard error (file descriptor 2), on every command that builds a world. :func:`import_pybullet`
imports it with descriptor 2 pointed at /dev/null for the duration of the import only, so a command's own
messages are what a person reads. Nothing else is hidden: an import that fails still raises."""
from __future__ import annotations

import os
import sys
from types import ModuleType


def import_pybullet() -> ModuleType:
    """``pybullet``, imported once without the build-time banner (a second call returns the imported module)."""
    if 'pybullet' in sys.modules:
        return sys.modules['pybullet']
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):     # no usable descriptor 2 (an embedded interpreter): plain
        import pybullet
        return pybullet
    try:
        with open(os.devnull, 'w') as devnull:
            os.dup2(devnull.fileno(), 2)
            try:
                import pybullet
            finally:
                os.dup2(saved, 2)
    finally:
        os.close(saved)
    return pybullet
