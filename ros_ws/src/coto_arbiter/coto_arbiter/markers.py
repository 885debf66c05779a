"""What a person watching the graph wants to see of one control step, as ``visualization_msgs/MarkerArray``
(Foxglove's 3D panel and RViz draw it): the car, coloured by who drove this step; the flag it drives to; the
flags reached in this episode; both candidates' shadow outcomes (where each would have put the car after
this step), the winner's solid, the loser's faded; and, under the horizon comparison, each candidate's continued
path (where its own controller would take the car over the TO's horizon), as a line in the candidate's colour. Messages only (no rclpy): the arbiter node publishes them on
``markers``, stamped with its command (the sim's time in lock-step).
"""
from __future__ import annotations

from typing import Optional, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from coto_arbiter.arbitration import Source

#: Colours (r, g, b): the TO's (blue), the policy's (orange), a fallback's (red), the flags'.
COLOURS = {Source.TO: (0.12, 0.47, 0.71), Source.RL: (1.0, 0.5, 0.05), Source.FALLBACK: (0.84, 0.15, 0.16)}
FLAG = (0.84, 0.15, 0.16)
REACHED = (0.17, 0.63, 0.17)
#: The racecar's size [m] (length, width, height), for the car's box.
CAR_SIZE_M = (0.45, 0.25, 0.12)
NAMESPACE = 'coto'


def _colour(rgb: Sequence[float], alpha: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha))


def _marker(marker_id: int, kind: int, frame: str, stamp: Time, rgb, alpha: float = 1.0,
            scale: Sequence[float] = (0.1, 0.1, 0.1), position: Sequence[float] = (0.0, 0.0, 0.0)) -> Marker:
    marker = Marker(ns=NAMESPACE, id=marker_id, type=kind, action=Marker.ADD, color=_colour(rgb, alpha))
    marker.header.frame_id, marker.header.stamp = frame, stamp
    marker.scale.x, marker.scale.y, marker.scale.z = (float(v) for v in scale)
    marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = (float(v) for v in position)
    marker.pose.orientation.w = 1.0
    return marker


def step_markers(stamp: Time, winner: Source, goal_xy: Optional[tuple[float, float]],
                 reached: Sequence[tuple[float, float]], outcomes_xy: Optional[Sequence[tuple[float, float]]],
                 odom_frame: str = 'odom', base_frame: str = 'base_link',
                 goal_radius_m: float = 0.2,
                 continuations_xy: Sequence[Sequence[float]] = ((), ())) -> MarkerArray:
    """The markers of one step. ``outcomes_xy``: the shadow end positions of ``[TO, RL]`` (None: not simulated,
    their markers are deleted); ``reached``: the flags reached so far in the episode; ``continuations_xy``: the
    continued paths of ``[TO, RL]`` as x0, y0, x1, y1, ... (empty: none, the line is deleted)."""
    markers = []
    car = _marker(0, Marker.CUBE, base_frame, stamp, COLOURS.get(winner, COLOURS[Source.FALLBACK]),
                  scale=CAR_SIZE_M, position=(0.0, 0.0, CAR_SIZE_M[2] / 2))
    car.frame_locked = True                      # it moves with base_link as /tf moves
    markers.append(car)
    if goal_xy is not None:
        markers.append(_marker(1, Marker.CYLINDER, odom_frame, stamp, FLAG, 0.8,
                               (2 * goal_radius_m, 2 * goal_radius_m, 0.3), (goal_xy[0], goal_xy[1], 0.15)))
    else:
        markers.append(Marker(ns=NAMESPACE, id=1, action=Marker.DELETE))
    flags = _marker(2, Marker.SPHERE_LIST, odom_frame, stamp, REACHED, 0.9, (0.2, 0.2, 0.2))
    flags.points = [Point(x=float(x), y=float(y), z=0.1) for x, y in reached]
    markers.append(flags)
    for marker_id, source, index in ((3, Source.TO, 0), (4, Source.RL, 1)):
        if outcomes_xy is None:
            markers.append(Marker(ns=NAMESPACE, id=marker_id, action=Marker.DELETE))
            continue
        x, y = outcomes_xy[index]
        size = 0.12 if winner is source else 0.08
        markers.append(_marker(marker_id, Marker.SPHERE, odom_frame, stamp, COLOURS[source],
                               1.0 if winner is source else 0.35, (size, size, size), (x, y, 0.05)))
    for marker_id, source, path in ((5, Source.TO, continuations_xy[0]), (6, Source.RL, continuations_xy[1])):
        if len(path) < 4:
            markers.append(Marker(ns=NAMESPACE, id=marker_id, action=Marker.DELETE))
            continue
        line = _marker(marker_id, Marker.LINE_STRIP, odom_frame, stamp, COLOURS[source],
                       0.9 if winner is source else 0.35, (0.03, 0.0, 0.0))
        line.points = [Point(x=float(path[k]), y=float(path[k + 1]), z=0.04) for k in range(0, len(path) - 1, 2)]
        markers.append(line)
    return MarkerArray(markers=markers)
