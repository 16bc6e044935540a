"""wamqp.parameters: the graph's flat parameter vector and its named pieces."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from wamqp.parameters import Layout, parameter_layout


def test_layout_views_are_contiguous_row_major_pieces() -> None:
    lay = Layout.of([("a", ()), ("b", (2, 3)), ("c", (4,))])
    assert lay.size == 1 + 6 + 4
    buf = np.arange(lay.size, dtype=float)
    assert lay.view(buf, "a").tolist() == [0.0]
    np.testing.assert_array_equal(lay.view(buf, "b"), [[1, 2, 3], [4, 5, 6]])
    view = lay.view(buf, "c")
    view[:] = -1.0  # a view, not a copy: writing it fills the buffer
    np.testing.assert_array_equal(buf[7:], -np.ones(4))


@pytest.mark.parametrize(("dimension", "twist"), [(2, 3), (3, 6)])
def test_parameter_layout_sizes_follow_the_joints_and_the_twist(dimension: int,
                                                                twist: int) -> None:
    lay = parameter_layout(7, dimension)
    for name in ("kth", "v_max", "q_min", "q_max"):
        assert lay.shapes[name] == (7,)
    for name in ("w_ext", "twist_max"):
        assert lay.shapes[name] == (twist,)
    ends = sorted((s.start, s.stop) for s in lay.slices.values())
    assert ends[0][0] == 0 and ends[-1][1] == lay.size
    assert all(a[1] == b[0] for a, b in itertools.pairwise(ends))  # no gap, no overlap
