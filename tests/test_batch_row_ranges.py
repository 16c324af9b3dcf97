"""The batched passes' row-by-index forms (planner_service.core.batch) against the
view-based tests they stand for.

* ``batch._relint_products_1_rows``: the one-row relative-interior test on the rows
  ``a[lo:hi]`` of a larger array, against the cone construction on the slice
  (``cones._relint_products``) and against hand-derived answers with rows outside the
  range that would change them if read;
* ``batch._analyze``'s meet tests written out over the packed rows: F-feasibility and
  the slots of ``C_m`` against every pair of group cones tested on its own
  (``cones._meets`` of the stacked rows, no pruning by the all-fixed cones).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_service.core import batch as B
from planner_service.core import cones as C
from planner_service.core.planner import analyze
from planner_service.core.scene import example_names, load_scene

TOL = C.TOL

_entry = st.one_of(
    st.floats(-2.0, 2.0, allow_nan=False, allow_subnormal=False),
    st.sampled_from([0.0, -0.0, TOL, -TOL, 2 * TOL, 0.5 * TOL, 1.0, -1.0]),
)


@st.composite
def ranged_case(draw):
    n = draw(st.integers(0, 9))
    lo = draw(st.integers(0, n))
    hi = draw(st.integers(lo, n))
    c0 = draw(st.sampled_from([0, 3]))
    p = 6 - c0
    a = np.array([draw(_entry) for _ in range(6 * n)], dtype=float).reshape(n, 6)
    b = np.array([draw(_entry) for _ in range(p)], dtype=float).reshape(1, p)
    x = np.array([draw(_entry)])
    return a, lo, hi, c0, b, x


@settings(max_examples=300, deadline=None)
@given(ranged_case())
def test_rows_by_index_decide_as_the_cone_construction_on_the_slice(case):
    a, lo, hi, c0, b, x = case
    part = np.ascontiguousarray(a[lo:hi])
    w = C._cone_work(C._work_rows(max(1, hi - lo)))
    expected = bool(C._relint_products(part, c0, b, x, w, TOL))
    assert bool(B._relint_products_1_rows(a, lo, hi, c0, b, x, TOL)) == expected
    assert bool(B._relint_products_1(part, c0, b, x, TOL)) == expected


@pytest.mark.parametrize(
    ("products", "x", "inside"),
    [
        ([1.0, 0.5], 0.3, True),  # a ray (+) inside the range
        ([1.0, 0.5], -0.3, False),
        ([-2.0], -1.0, True),  # a ray (−)
        ([1.0, -0.5], -4.0, True),  # both signs: the whole line
        ([0.0], 0.0, True),  # {0}: its relative interior is {0}
        ([0.0], 1.0, False),
        ([], 0.0, True),  # no rows in the range: {0}
        ([], 1.0, False),
    ],
)
def test_rows_outside_the_range_are_not_read(products, x, inside):
    # Two rows before and after the range whose products (-5 and +5) would make any
    # ray a line, and {0} a line, if they were read.
    k = len(products)
    a = np.zeros((k + 4, 6))
    a[:2, 0] = [-5.0, 5.0]
    a[2 : 2 + k, 0] = products
    a[2 + k :, 0] = [5.0, -5.0]
    b = np.zeros((1, 6))
    b[0, 0] = 1.0
    xs = np.array([x])
    assert bool(B._relint_products_1_rows(a, 2, 2 + k, 0, b, xs, TOL)) is inside


def _stacked_meets(env, i: int, hand, j: int) -> bool:
    """Whether C_e(i) ∩ C_h(j) ≠ {0}, from the two cones' rows stacked (one test)."""
    e, h = B._cone_at(env, i), B._cone_at(hand, j)
    ineq = np.vstack((e.facets, h.facets)).reshape(-1, 3)
    eq = np.vstack((e.complement, h.complement)).reshape(-1, 3)
    return bool(C._meets(C.Halfspaces(np.ascontiguousarray(ineq), np.ascontiguousarray(eq)), TOL))


@pytest.mark.parametrize("name", example_names())
def test_analysis_slots_are_the_pairs_that_meet(name):
    a = analyze(load_scene(name))
    env, hand = a.space.env, a.space.hand
    s = a.system
    pe, ph = env.wrench_cones.packed, hand.wrench_cones.packed
    got = B.analyze_groups(pe, ph, env.index["f" * s.n_env], hand.index["f" * s.n_hand], TOL)
    ne, nh = len(env.modes), len(hand.modes)
    meets = [_stacked_meets(pe, m // nh, ph, m % nh) for m in range(ne * nh)]
    # The cones that meet get consecutive slots in mode order; the others -1.
    expected = np.full(ne * nh, -1, np.int64)
    expected[np.flatnonzero(meets)] = np.arange(sum(meets))
    assert got.slot.tolist() == expected.tolist()
    assert got.mode_cones.offsets.shape[1] == sum(meets) + 1
    # F-feasible modes meet (C_m ≠ {0} needs a non-zero common point).
    assert all(meets[m] for m in np.flatnonzero(got.feasible))
