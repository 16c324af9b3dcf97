"""The one-pass forms of the cone and margin loops (planner_service.core.cones,
planner_service.core.margins) against the plain two-pass loops they replace.

``cones._add_crosses`` tests a direction ``x`` and its opposite ``−x`` in one pass
over the constraint rows, reading the constraints as a count of ``rows`` rather than
as separate arrays; ``margins._depth`` writes the per-facet helpers out over
indices. Both claim the same answers bit for bit. Here a plain Python transcription
of the two-pass rule (every direction tested on its own, docs/method.md §5) and the
per-facet helpers :func:`~planner_service.core.margins._facet_depth` give the
expected values, on small integer rows where ties, parallel rows and zero products
occur exactly.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import derandomized

from planner_service.core.cones import TOL, _add_crosses, _cone_data
from planner_service.core.margins import _depth, _facet_depth

HYP = derandomized(60)

int_vec = st.lists(st.integers(-2, 2), min_size=3, max_size=3)
row_list = st.lists(int_vec, min_size=0, max_size=6).map(
    lambda v: np.array(v, float).reshape(-1, 3)
)


def _two_pass(rows: np.ndarray, ni: int, u, with_u: bool, first: bool) -> list[tuple]:
    """The directions ``±(a × b)/|a × b|`` inside ``{rows[:ni] x >= 0, rows[ni:] x = 0}``
    (within TOL), each direction tested on its own, duplicates (within TOL) dropped."""
    m = rows.shape[0]
    pairs = (
        [(u, rows[j]) for j in range(m)]
        if with_u
        else [(rows[i], rows[j]) for i in range(m) for j in range(i + 1, m)]
    )
    found: list[tuple] = []
    for a, b in pairs:
        c = (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
        cn = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        if cn <= TOL:
            continue
        for sign in (1.0, -1.0):
            x = (sign * (c[0] / cn), sign * (c[1] / cn), sign * (c[2] / cn))
            dots = [r[0] * x[0] + r[1] * x[1] + r[2] * x[2] for r in rows]
            if any(d < -TOL for d in dots[:ni]) or any(abs(d) > TOL for d in dots[ni:]):
                continue
            if first:
                return [x]
            if not any(all(abs(p - q) <= TOL for p, q in zip(f, x, strict=True)) for f in found):
                found.append(x)
    return found


@settings(HYP)
@given(rows=row_list, data=st.data())
def test_add_crosses_equals_the_two_pass_rule(rows, data):
    m = rows.shape[0]
    ni = data.draw(st.integers(0, m))
    with_u = data.draw(st.booleans())
    u = (0.0, 0.0, 1.0)
    expect = _two_pass(rows, ni, u, with_u, first=False)
    buf = np.zeros((2 * m * m + 2, 3))
    k = _add_crosses(buf, 0, u, with_u, np.ascontiguousarray(rows), m, ni, TOL, False)
    assert k == len(expect)
    assert np.array_equal(buf[:k], np.array(expect).reshape(-1, 3))  # same bits, same order
    hit = _add_crosses(buf, 0, u, with_u, np.ascontiguousarray(rows), m, ni, TOL, True)
    assert hit == (1 if _two_pass(rows, ni, u, with_u, first=True) else 0)


@settings(HYP)
@given(outer=row_list, inner=row_list)
def test_depth_equals_the_per_facet_helpers(outer, inner):
    c = _cone_data(np.ascontiguousarray(outer), TOL)
    edges = _cone_data(np.ascontiguousarray(inner), TOL).rays
    for fan in (False, True):
        expect = math.inf
        for j in range(c.facets.shape[0]):
            expect = min(expect, _facet_depth(c.facets[j], c.rays, fan, edges))
        got = _depth(c.facets, c.rays, fan, edges)
        assert got == expect or (math.isnan(got) and math.isnan(expect))
