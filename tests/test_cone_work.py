"""The scratch-buffer cone builders of planner_service.core.cones (``ConeWork``).

The batched kernels build cone after cone in one :class:`ConeWork`; a buffer too
small for a cone is replaced by a fresh array for that cone. A one-row workspace
makes every buffer too small, so these tests run every replacement path and check
the result against the LP oracles (tests/oracles.py), and against a workspace large
enough for all of it (the same arrays, bit for bit: the buffers change where rows
are kept, never the arithmetic).
"""

from __future__ import annotations

import numpy as np
import oracles as O
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import derandomized

from planner_service.core.cones import (
    TOL,
    Halfspaces,
    _cone_data,
    _cone_work,
    _generated_cone,
    _intersection_into,
    _new_buffers,
    _pack,
    _packed_result,
    cone_from_generators,
)

HYP = derandomized(25)

#: Rows of a workspace no cone of these tests outgrows: a cone of at most 5
#: generators has at most 5 facets and 3 complement rows, so an intersection's ray
#: search has r <= 16 rows and needs 2 (r + 3)² + 2 rows for its cross products.
LARGE = 2 * (16 + 3) ** 2 + 2

# Small integer generators: collinear, coplanar and opposite ones occur exactly.
int_vec = st.lists(st.integers(-2, 2), min_size=3, max_size=3)
gen_list = st.lists(int_vec, min_size=0, max_size=5).map(
    lambda v: np.array(v, float).reshape(-1, 3)
)


def _same_arrays(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        assert x.shape == y.shape
        assert np.array_equal(x, y)


@settings(HYP)
@given(G=gen_list)
def test_generated_cone_in_a_too_small_workspace(G):
    small = _generated_cone(G, G.shape[0], _cone_work(1), TOL)
    large = _generated_cone(G, G.shape[0], _cone_work(LARGE), TOL)
    _same_arrays(small, large)
    gens = np.vstack((small.lineality, -small.lineality, small.rays))
    assert O.lp_cones_equal(gens, G)


@settings(HYP, max_examples=20)
@given(G1=gen_list, G2=gen_list)
def test_intersection_in_a_too_small_workspace(G1, G2):
    c1, c2 = cone_from_generators(G1), cone_from_generators(G2)
    h1, h2 = Halfspaces(c1.facets, c1.complement), Halfspaces(c2.facets, c2.complement)
    small = _intersection_into(h1, h2, _cone_work(1), TOL)
    large = _intersection_into(h1, h2, _cone_work(LARGE), TOL)
    _same_arrays(small, large)
    assert (small.span.shape[0] > 0) == O.lp_intersection_nonzero(G1, G2)
    gens = np.vstack((small.lineality, -small.lineality, small.rays))
    assert O.lp_cones_equal(gens, O.intersection_generators(G1, G2))


def test_workspace_is_reused_cone_after_cone():
    # Two different cones built in one workspace: the second is right although the
    # first one's rows are still in the buffers (orthant, then a ray).
    w = _cone_work(LARGE)
    first = _generated_cone(np.eye(3), 3, w, TOL)
    assert first.rays.shape == (3, 3) and first.facets.shape == (3, 3)
    second = _generated_cone(np.array([[0.0, 0.0, 2.0]]), 1, w, TOL)
    assert np.array_equal(second.rays, [[0.0, 0.0, 1.0]])
    assert second.lineality.shape == (0, 3) and second.span.shape == (1, 3)


def test_packing_grows_its_buffer_and_keeps_every_field():
    # _new_buffers(n) starts with 8 n + 8 rows per field. A cone of 40 generators
    # around a circle has 40 rays and 40 facets, so packing two of them (and two small
    # cones) as 4 cones outgrows the 40 first rows, then the 80 of the grown buffer;
    # each growth must carry the rows of every field packed so far. The packed rows of
    # cone i, field j are then cone i's own array j, in order.
    th = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    circle = np.c_[np.cos(th), np.sin(th), np.ones(40)]
    tilted = circle @ np.array([[1.0, 0.0, 0.0], [0.0, 0.8, 0.6], [0.0, -0.6, 0.8]])
    cones = [
        _cone_data(np.eye(3), TOL),
        _cone_data(circle, TOL),
        _cone_data(np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]), TOL),
        _cone_data(tilted, TOL),
    ]
    assert cones[1].rays.shape[0] == 40 and cones[3].facets.shape[0] == 40
    buf, counts, offsets = _new_buffers(len(cones))
    start_rows = buf.shape[1]
    for i, c in enumerate(cones):
        buf = _pack(c, buf, counts, offsets, i)
    assert buf.shape[1] > 2 * start_rows  # grew twice
    packed = _packed_result(buf, counts, offsets)
    for j in range(5):
        rows = packed[j]
        assert rows.shape[0] == sum(c[j].shape[0] for c in cones)
        for i, c in enumerate(cones):
            assert np.array_equal(rows[offsets[j, i] : offsets[j, i + 1]], c[j])
