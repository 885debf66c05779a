"""The markers of a step (coto_arbiter.markers): the horizon comparison's continued paths as lines, deleted when a
step has none."""
import pytest

pytest.importorskip('visualization_msgs')

from builtin_interfaces.msg import Time  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from coto_arbiter.arbitration import Source  # noqa: E402
from coto_arbiter.markers import COLOURS, step_markers  # noqa: E402


def test_each_candidates_continued_path_is_a_line_in_its_colour_the_winners_solid():
    markers = step_markers(Time(sec=1), Source.RL, (2.0, 1.0), [], [(0.1, 0.0), (0.2, 0.0)],
                           continuations_xy=((0.1, 0.0, 0.5, 0.1, 0.9, 0.3), (0.2, 0.0, 0.8, 0.0))).markers
    lines = {m.id: m for m in markers if m.type == Marker.LINE_STRIP}
    assert sorted(lines) == [5, 6]
    assert [(p.x, p.y) for p in lines[5].points] == [(0.1, 0.0), (0.5, 0.1), (0.9, 0.3)]
    assert [(p.x, p.y) for p in lines[6].points] == [(0.2, 0.0), (0.8, 0.0)]
    assert (lines[6].color.r, lines[6].color.a) == (COLOURS[Source.RL][0], 0.9)       # the winner's, solid
    assert lines[5].color.a < lines[6].color.a


def test_a_step_without_continuations_deletes_the_lines():
    markers = step_markers(Time(sec=1), Source.TO, (2.0, 1.0), [], None).markers
    deleted = {m.id for m in markers if m.action == Marker.DELETE}
    assert {3, 4, 5, 6} <= deleted
