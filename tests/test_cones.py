"""Exact cones of the core (planner_service.core.cones) against LP membership.

Expected kinds come from hand reasoning on explicit generators; membership,
intersection, equality and projections are checked against one-LP-per-question
oracles (tests/oracles.py).  Random generators are small integer vectors, so
degenerate configurations (collinear, coplanar, opposite generators) occur
exactly and often.
"""

from __future__ import annotations

import math

import numpy as np
import oracles as O
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import derandomized

from planner_service.core.cones import (
    angular_projection,
    cone_from_generators,
    cones_equal,
    intersect_cones,
)

HYP = derandomized(30)

#: LP relative residuals below INSIDE are "in the cone", above OUTSIDE "out";
#: samples in between are too close to the boundary to judge and not compared.
INSIDE, OUTSIDE = 1e-10, 1e-6
#: The core's facet/complement tolerance on unit vectors (loose enough for both).
GEOM_TOL = 1e-8

e1, e2, e3 = np.eye(3)

# (name, generators, expected kind) — kinds by hand:
CATALOGUE = [
    ("zero", np.zeros((0, 3)), "zero"),
    ("zero-vectors", np.zeros((2, 3)), "zero"),
    ("ray", [e1, 2 * e1], "ray"),
    ("line", [e1, -e1], "line"),
    ("fan", [e1, e2, e1 + e2], "fan"),
    ("wide-fan", [e1, -e1 + 0.1 * e2], "fan"),  # angle just under π
    ("half-plane", [e1, -e1, e2], "half-plane"),
    ("plane", [e1, e2, -e1 - e2], "plane"),
    ("plane-4", [e1, -e1, e2, -e2], "plane"),
    ("pointed", [e1, e2, e3], "pointed"),
    (
        "pointed-friction",
        [[0.3, 1, 0.2], [-0.3, 1, 0.2], [0.3, 1, -0.2], [-0.3, 1, -0.2]],
        "pointed",
    ),
    ("wedge", [e1, -e1, e2, e3], "wedge"),
    ("half-space", [e1, -e1, e2, -e2, e3], "half-space"),
    ("half-space-3", [e1, e2, -e1 - e2, e3], "half-space"),
    ("space", [e1, e2, e3, -e1 - e2 - e3], "space"),
]


def sample_points(G, rng, n=30):
    """Random points plus points on faces (combinations with some zero weights)."""
    G = np.asarray(G, float).reshape(-1, 3)
    pts = list(rng.standard_normal((n, 3)))
    for _ in range(n):
        if len(G):
            w = rng.random(len(G)) * (rng.random(len(G)) < 0.5)
            pts.append(w @ G)
    pts += [np.zeros(3)] + [g for g in G]
    return pts


def check_membership(cone, G, pts):
    compared = 0
    for x in pts:
        nx = np.linalg.norm(x)
        res = O.lp_cone_residual(G, x) / max(nx, 1e-300)
        if nx < 1e-12 or res <= INSIDE:
            assert cone.contains(x), (x, res)
            compared += 1
        elif res >= OUTSIDE:
            assert not cone.contains(x), (x, res)
            compared += 1
    return compared


def check_representation(cone, G):
    """facets contain the generators; complement annihilates them; rays+lineality
    generate the same cone; each facet is supported by generators."""
    G = np.asarray(G, float).reshape(-1, 3)
    Gn = [g / np.linalg.norm(g) for g in G if np.linalg.norm(g) > 1e-12]
    for g in Gn:
        assert np.all(cone.facets @ g >= -GEOM_TOL)
        assert np.all(np.abs(cone.complement @ g) <= GEOM_TOL)
    gens = np.asarray(cone.generators).reshape(-1, 3)
    assert O.lp_cones_equal(gens, np.array(Gn).reshape(-1, 3))
    assert cone.dim == O.rank(np.array(Gn).reshape(-1, 3))
    # a facet of a d-dim cone is tight on generators spanning a (d−1)-dim space
    for f in cone.facets:
        tight = [g for g in Gn if abs(f @ g) <= 1e-7]
        assert O.rank(np.array(tight).reshape(-1, 3)) == cone.dim - 1


@pytest.mark.parametrize("name,G,kind", CATALOGUE, ids=[c[0] for c in CATALOGUE])
def test_degenerate_catalogue(name, G, kind):
    cone = cone_from_generators(np.asarray(G, float).reshape(-1, 3))
    assert cone.kind == kind
    rng = np.random.default_rng(len(name))
    assert check_membership(cone, G, sample_points(G, rng)) > 20
    check_representation(cone, G)


def test_catalogue_facet_counts_by_hand():
    # pointed orthant: 3 facets with inward normals e1, e2, e3
    c = cone_from_generators(np.eye(3))
    assert sorted(map(tuple, np.round(c.facets, 12))) == sorted(map(tuple, np.eye(3)))
    # half-space z >= 0: one facet e3; whole space: none; plane: none
    c = cone_from_generators(np.array([e1, -e1, e2, -e2, e3]))
    assert np.allclose(c.facets, [e3])
    assert cone_from_generators(np.array([e1, e2, e3, -e1 - e2 - e3])).facets.shape[0] == 0
    assert cone_from_generators(np.array([e1, -e1, e2, -e2])).facets.shape[0] == 0
    # fan cone(e1, e2): two in-plane facets, normals e2 (at ray e1) and e1 (at ray e2)
    c = cone_from_generators(np.array([e1, e2]))
    assert sorted(map(tuple, np.round(c.facets, 12))) == sorted(map(tuple, [e1, e2]))
    # wedge cone(±e1, e2, e3): facets e2, e3
    c = cone_from_generators(np.array([e1, -e1, e2, e3]))
    assert sorted(map(tuple, np.round(c.facets, 12))) == sorted(map(tuple, [e2, e3]))


int_vec = st.tuples(*[st.integers(-2, 2)] * 3).map(lambda t: np.array(t, float))
gen_list = st.lists(int_vec, min_size=0, max_size=5).map(
    lambda v: np.array(v, float).reshape(-1, 3)
)


@HYP
@given(G=gen_list, seed=st.integers(0, 2**16))
def test_random_cone_membership_and_representation(G, seed):
    cone = cone_from_generators(G)
    check_membership(cone, G, sample_points(G, np.random.default_rng(seed), n=5))
    check_representation(cone, G)


@settings(HYP, max_examples=20)
@given(G1=gen_list, G2=gen_list, seed=st.integers(0, 2**16))
def test_random_intersection_agrees_with_lp(G1, G2, seed):
    c1, c2 = cone_from_generators(G1), cone_from_generators(G2)
    cm = intersect_cones(c1, c2)
    assert (not cm.is_zero) == O.lp_intersection_nonzero(G1, G2)
    # the core's intersection equals the oracle's exact intersection
    ref = O.intersection_generators(G1, G2)
    assert O.lp_cones_equal(np.asarray(cm.generators).reshape(-1, 3), ref)
    rng = np.random.default_rng(seed)
    pts = sample_points(G1, rng, 6) + sample_points(G2, rng, 6) + list(ref)
    for x in pts:
        nx = np.linalg.norm(x)
        if nx < 1e-12:
            continue
        r1 = O.lp_cone_residual(G1, x) / nx
        r2 = O.lp_cone_residual(G2, x) / nx
        if r1 <= INSIDE and r2 <= INSIDE:
            assert cm.contains(x)
        elif max(r1, r2) >= OUTSIDE:
            assert not cm.contains(x)


@HYP
@given(
    G=gen_list.filter(lambda g: len(g) > 0),
    extra=st.lists(st.floats(0, 2), min_size=1, max_size=3),
    drop=st.integers(0, 4),
)
def test_equality_agrees_with_lp(G, extra, drop):
    a = cone_from_generators(G)
    # adding non-negative combinations of generators never changes the cone
    W = np.array([np.roll(extra + [0.0] * len(G), i)[: len(G)] for i in range(len(extra))])
    assert cones_equal(a, cone_from_generators(np.vstack([G, W @ G])))
    assert cones_equal(a, cone_from_generators(G[::-1] * 3.0))
    # dropping one generator: equal iff the LP says so
    H = np.delete(G, drop % len(G), axis=0)
    assert cones_equal(a, cone_from_generators(H)) == O.lp_cones_equal(G, H)


def test_equality_of_different_generator_sets_by_hand():
    # half-plane: cone(±e1, e2) = cone(e1, −e1 + e2, −e1, e1 + e2)
    assert cones_equal(
        cone_from_generators(np.array([e1, -e1, e2])),
        cone_from_generators(np.array([e1, -e1 + e2, -e1, e1 + e2])),
    )
    # a fan and its ray are not equal; {0} equals {0}
    assert not cones_equal(
        cone_from_generators(np.array([e1, e2])), cone_from_generators(np.array([e1]))
    )
    assert cones_equal(
        cone_from_generators(np.zeros((0, 3))), cone_from_generators(np.zeros((1, 3)))
    )


def random_orthonormal_rows(rng, d):
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return Q[:d]


@HYP
@given(G=gen_list, d=st.sampled_from([1, 2]), seed=st.integers(0, 2**16))
def test_angular_projection_agrees_with_lp(G, d, seed):
    # P(C) = cone(P g): a direction u is in it iff the LP residual of u is 0.
    rng = np.random.default_rng(seed)
    P = random_orthonormal_rows(rng, d)
    proj = angular_projection(cone_from_generators(G), P)
    PG = (G @ P.T).reshape(-1, d)
    angles = [0.0, math.pi] if d == 1 else list(np.linspace(0, 2 * math.pi, 48, endpoint=False))
    # also the projected generators' own directions (boundary of the projection)
    for g in PG:
        if np.linalg.norm(g) > 1e-9:
            angles.append(math.atan2(g[1], g[0]) if d == 2 else (0.0 if g[0] > 0 else math.pi))
    for a in angles:
        u = np.array([math.cos(a), math.sin(a)])[:d]
        if d == 1 and abs(u[0]) < 0.5:
            continue
        if d == 1:
            u = np.sign(u)
        res = O.lp_cone_residual(PG, u)
        if res <= 1e-9:
            assert proj.contains(a), (a, res)
        elif res >= 1e-6:
            assert not proj.contains(a), (a, res)
    assert proj.is_empty == (O.rank(PG) == 0)


def test_angular_projection_hand_cases():
    # The orthant projected on the xy-plane is the quarter fan [0, π/2]; on the
    # line e1 − e2 (1-D) both directions.
    P = np.array([e1, e2])
    proj = angular_projection(cone_from_generators(np.eye(3)), P)
    assert proj.contains(0.0) and proj.contains(math.pi / 4) and proj.contains(math.pi / 2)
    assert not proj.contains(math.pi) and not proj.contains(-0.1)
    proj = angular_projection(
        cone_from_generators(np.eye(3)), np.array([[1, -1, 0]]) / math.sqrt(2)
    )
    assert proj.contains(0.0) and proj.contains(math.pi)
    # a ray along the projection kernel projects to {0}
    proj = angular_projection(cone_from_generators(np.array([e3])), P)
    assert proj.is_empty


def test_kernel_cache_stamp_covers_every_kernel_module():
    # A cached kernel embeds the kernels it calls from other modules, so its cache must
    # be invalidated when any of them changes (planner_service/core/_jit.py).
    from pathlib import Path

    from planner_service.core import _jit

    core = Path(_jit.__file__).parent
    users = {p.name for p in core.glob("*.py") if "_jit import kernel" in p.read_text()}
    assert users and users <= set(_jit.KERNEL_MODULES)
    # ... and the compiled kernels really use that stamp.
    from planner_service.core.cones import _cone_data

    cache = getattr(_cone_data, "_cache", None)
    if not hasattr(cache, "_impl"):  # NUMBA_DISABLE_JIT: nothing is cached
        return
    assert cache._impl.locator.get_source_stamp() == _jit.kernel_sources_stamp()
