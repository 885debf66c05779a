"""The ``main()`` of a coto node that serves until it is shut down (sim, planner, learner).

Init, build the node, spin, exit cleanly on Ctrl-C / SIGTERM / an external shutdown: exit code 0. A node whose
configuration is refused (an out-of-range parameter, a missing or corrupt file) prints one line naming the
problem and exits with 2, never a traceback: the configuration is the user's to fix.
"""
from __future__ import annotations

import gc
import sys
from typing import Callable, Optional, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node


def freeze_start_up_objects() -> None:
    """Move every object alive now (the imports: our modules, rclpy, torch, CasADi, PyBullet - by far the
    most) out of the cyclic garbage collector's reach.

    Python's full collections walk every tracked object: 20 ms in the sim, 70-80 ms in the learner (torch)
    on this machine, at moments nobody chooses - a missed control period. Imported modules live as long as
    the process, so nothing is lost by never scanning them again; what is allocated afterwards (the node
    included) is collected as usual, and a full collection then takes well under a millisecond.
    """
    gc.collect()
    gc.freeze()


def run_node(program: str, make_node: Callable[[], Node],
             configuration_errors: Sequence[type[BaseException]] = (ValueError, ParameterException),
             args: Optional[list[str]] = None) -> int:
    # Before the node exists: a node that its peers have discovered but that does not spin yet (a collection
    # of the learner's start-up objects takes ~80 ms) makes their first requests late.
    freeze_start_up_objects()
    rclpy.init(args=args)
    node: Optional[Node] = None
    try:
        try:
            node = make_node()
        except tuple(configuration_errors) as error:
            print(f'{program}: invalid configuration: {error}', file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        # spin_once in a loop, not rclpy.spin(): spin can hang on SIGINT/SIGTERM under load (design.md §5).
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
