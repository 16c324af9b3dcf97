"""Shortcuts of Procedure WrenchStamping's batched pass (planner_service.core.batch,
planner_service.core.hybrid_servoing) against the full cone constructions they stand for.

* ``batch._relint_products_1``: the relative-interior test of a one-row product cone
  from the products' signs, against ``cones._relint_products`` (which builds the cone),
  and against hand-derived answers;
* ``hybrid_servoing._crashing_into``: the crashing check stopping at the first witness
  of ``C_AF ∩ C_v ≠ {0}``, against the intersection built in full
  (``cones.intersect_cones``), and against hand-derived answers;
* ``batch._equality_rows_into``: the rows of ``N_m`` written in place, against
  ``modes._natural_constraints``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_service.core import batch as B
from planner_service.core import cones as C
from planner_service.core import hybrid_servoing as H
from planner_service.core import modes as M

TOL = C.TOL

# Entries of generators and rows: mostly generic, with exact zeros and values at the
# zero threshold, where the shortcut and the construction must still agree.
_entry = st.one_of(
    st.floats(-2.0, 2.0, allow_nan=False, allow_subnormal=False),
    st.sampled_from([0.0, -0.0, TOL, -TOL, 2 * TOL, 0.5 * TOL, 1.0, -1.0]),
)


def _rows(draw, n: int, p: int) -> np.ndarray:
    values = [draw(_entry) for _ in range(n * p)]
    return np.array(values, dtype=float).reshape(n, p)


@st.composite
def one_row_case(draw):
    n = draw(st.integers(0, 7))
    c0 = draw(st.sampled_from([0, 3]))
    p = 6 - c0
    a = _rows(draw, n, 6)
    if n and draw(st.booleans()):  # repeated and opposite rows: lines, duplicates
        a[draw(st.integers(0, n - 1))] = -a[0]
    b = _rows(draw, 1, p)
    x = np.array([draw(_entry)])
    return np.ascontiguousarray(a), c0, np.ascontiguousarray(b), x


@settings(max_examples=300, deadline=None)
@given(one_row_case())
def test_one_row_relint_test_decides_as_the_cone_construction(case):
    a, c0, b, x = case
    w = C._cone_work(C._work_rows(max(1, a.shape[0])))
    assert bool(B._relint_products_1(a, c0, b, x, TOL)) == bool(
        C._relint_products(a, c0, b, x, w, TOL)
    )


@pytest.mark.parametrize(
    ("products", "x", "inside"),
    [
        ([1.0, 0.5, 2.0], 0.3, True),  # a ray (+): x > 0 is inside it
        ([1.0, 0.5, 2.0], -0.3, False),
        ([1.0, 0.5, 2.0], 0.0, False),  # 0 is the ray's apex, not its relative interior
        ([-1.0, -3.0], -2.0, True),  # a ray (−)
        ([-1.0, -3.0], 2.0, False),
        ([1.0, -0.5], 7.0, True),  # both signs: the whole line, 0 included
        ([1.0, -0.5], 0.0, True),
        ([0.0, 0.0], 0.0, True),  # only zero products: the cone {0}, whose relint is {0}
        ([0.0, 0.0], 1.0, False),
        ([], 0.0, True),
        ([0.5 * TOL, 1.0], -1.0, False),  # a product below the threshold counts as zero
    ],
)
def test_one_row_relint_test_hand_cases(products, x, inside):
    # Generators e_0 * s_i in the first column, the row b = e_0: the products are s_i.
    a = np.zeros((len(products), 6))
    a[:, 0] = products
    b = np.zeros((1, 6))
    b[0, 0] = 1.0
    xs = np.array([x])
    w = C._cone_work(C._work_rows(max(1, len(products))))
    assert bool(B._relint_products_1(a, 0, b, xs, TOL)) is inside
    assert bool(C._relint_products(a, 0, b, xs, w, TOL)) is inside
    assert bool(B._relint_test(a, 0, b, xs, w, TOL)) is inside


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


@st.composite
def crash_case(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    k = draw(st.integers(1, 6))
    gens = rng.normal(size=(k, 3))
    if draw(st.booleans()):  # planar / degenerate all-fixed cones
        gens[:, 2] = 0.0
    n_av = draw(st.integers(1, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rows = np.ascontiguousarray(q[:n_av])
    if draw(st.booleans()):  # a row along a generator: a touching velocity cone
        rows[0] = -_unit(gens[0])
        if n_av > 1:
            q2, _ = np.linalg.qr(np.vstack([rows[0], rng.normal(size=(2, 3))]).T)
            rows = np.ascontiguousarray(q2.T[:n_av])
    omega = rng.normal(size=n_av)
    zero = draw(st.lists(st.booleans(), min_size=n_av, max_size=n_av))
    omega[np.array(zero)] = 0.0
    return gens, rows, omega


@settings(max_examples=200, deadline=None)
@given(crash_case())
def test_crash_check_decides_as_the_full_intersection(case):
    gens, rows, omega = case
    all_fixed = C.cone_from_generators(gens)
    v_gens = H._velocity_cone_generators(rows, omega, H.ZERO_VELOCITY_TOL)
    full = not C.intersect_cones(all_fixed, C.cone_from_generators(v_gens)).is_zero
    w = C._cone_work(C._work_rows(8))
    fast = H._crashing_into(all_fixed.halfspaces, rows, omega, H.ZERO_VELOCITY_TOL, w, TOL)
    assert bool(fast) == full


@pytest.mark.parametrize(
    ("row", "omega", "crash"),
    [
        ((0.0, 0.0, 1.0), 1.0, False),  # C_v = the ray −z, outside {z >= 0} but for 0
        ((0.0, 0.0, -1.0), 1.0, True),  # C_v = the ray +z, inside {z >= 0}
        ((0.0, 0.0, 1.0), 0.0, True),  # ω = 0: C_v is the z line, which meets {z >= 0}
        ((1.0, 0.0, 0.0), 1.0, True),  # the ray −x lies in the plane z = 0 of {z >= 0}
    ],
)
def test_crash_check_hand_cases(row, omega, crash):
    # C_AF: the half-space z >= 0 (generators ±x, ±y, +z).
    gens = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]])
    all_fixed = C.cone_from_generators(gens)
    rows = np.array([row])
    w = C._cone_work(C._work_rows(8))
    got = H._crashing_into(
        all_fixed.halfspaces, rows, np.array([omega]), H.ZERO_VELOCITY_TOL, w, TOL
    )
    assert bool(got) is crash


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 4), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_equality_rows_are_the_natural_constraints(ne, nh, seed):
    rng = np.random.default_rng(seed)
    en, et, hn, ht = (rng.normal(size=(k, 3)) for k in (ne, ne, nh, nh))
    ec = rng.integers(0, 4, size=ne).astype(np.int8)
    hc = rng.integers(0, 4, size=nh).astype(np.int8)
    out = np.full((2 * (ne + nh), 6), np.nan)
    r = B._equality_rows_into(en, et, ec, False, out, 0)
    r = B._equality_rows_into(hn, ht, hc, True, out, r)
    N = M._natural_constraints(en, et, ec, hn, ht, hc)[0]
    assert out[:r].shape == N.shape and out[:r].tobytes() == N.tobytes()
