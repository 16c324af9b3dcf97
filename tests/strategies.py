"""Shared hypothesis strategies and helpers for the geometry tests.

Raw contact geometry (lists of :class:`oracles.RawContact`) drawn from grids, and
the core's :class:`~planner_service.core.contacts.ContactSystem` built from it.
Used by tests/test_modes.py, tests/test_margins.py and tests/test_stamping.py (and
``exact_bits`` by the replan-cache tests), so that test modules never import each other;
``derandomized`` gives the geometry tests' hypothesis settings.
"""

from __future__ import annotations

import math

import numpy as np
import oracles as O
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st

from planner_service.core.contacts import ContactSystem


def derandomized(max_examples: int) -> settings:
    """Hypothesis settings of the geometry tests: the same examples on every run (no
    database, no shrinking phase), no deadline (a first call may compile kernels)."""
    return settings(
        max_examples=max_examples,
        derandomize=True,
        deadline=None,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


def exact_bits(x):
    """``x`` (a JSON-ready document, e.g. a Selection's ``to_dict()``) with every float as
    its exact bits (``float.hex``): documents compare equal only when bit for bit equal."""
    if isinstance(x, dict):
        return {k: exact_bits(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [exact_bits(v) for v in x]
    if isinstance(x, float):
        return x.hex()
    return x


def core_system(env, hand, hand_pose, L=0.15):
    """The core's ContactSystem for raw geometry (lists of RawContact)."""
    return ContactSystem.from_arrays(
        hand_position=np.array(hand_pose[:2], float),
        hand_angle=float(hand_pose[2]),
        env_positions=np.array([c.position for c in env], float).reshape(-1, 2),
        env_normals=np.array([c.normal for c in env], float).reshape(-1, 2),
        env_friction=np.array([c.friction for c in env], float),
        hand_positions=np.array([c.position for c in hand], float).reshape(-1, 2),
        hand_normals=np.array([c.normal for c in hand], float).reshape(-1, 2),
        hand_friction=np.array([c.friction for c in hand], float),
        characteristic_length=L,
    )


def both(env, hand, hand_pose, L=0.15):
    """The core's and the oracle's contact systems of the same raw geometry."""
    return core_system(env, hand, hand_pose, L), O.oracle_system(env, hand, hand_pose, L)


def unit(angle):
    """The unit vector at ``angle`` (radians) as a tuple."""
    return (math.cos(angle), math.sin(angle))


# Geometry is drawn from grids (positions in steps of 5 mm, angles in steps of
# 5°): exact degeneracies (equal normals, collinear points) are then exact, and
# everything else is separated from degeneracy by far more than any solver
# tolerance.  (Off-grid floats produce slivers such as two normals 1e-7 rad apart,
# where "non-empty" depends only on the tolerance.)
coord = st.integers(-20, 20).map(lambda i: 0.005 * i)
ang = st.integers(-36, 35).map(lambda k: k * math.pi / 36)
mu_st = st.sampled_from([0.0, 0.2, 0.5, 1.0, 1.5])


@st.composite
def contact_group(draw, kmin=1, kmax=4):
    """1–4 contacts, generic or from a degenerate family."""
    k = draw(st.integers(kmin, kmax))
    family = draw(
        st.sampled_from(["generic", "line", "parallel", "same-point", "opposed", "duplicate"])
    )
    out = []
    if family == "generic":
        for _ in range(k):
            out.append(O.RawContact((draw(coord), draw(coord)), unit(draw(ang)), draw(mu_st)))
    elif family in ("line", "parallel"):
        # contacts on a (tilted) line with the same normal: a tilted table ("line"),
        # or parallel normals at arbitrary points ("parallel")
        tilt = draw(ang)
        n = unit(tilt + math.pi / 2)
        base = np.array([draw(coord), draw(coord)])
        for _ in range(k):
            if family == "line":
                p = base + draw(coord) * np.array(unit(tilt))
            else:
                p = np.array([draw(coord), draw(coord)])
            out.append(O.RawContact(tuple(p), n, draw(mu_st)))
    elif family == "same-point":
        p = (draw(coord), draw(coord))
        for _ in range(k):
            out.append(O.RawContact(p, unit(draw(ang)), draw(mu_st)))
    elif family == "opposed":
        # alternating opposed normals (the object pinched between two faces)
        a = draw(ang)
        for i in range(k):
            p = (draw(coord), draw(coord))
            out.append(O.RawContact(p, unit(a + (0 if i % 2 == 0 else math.pi)), draw(mu_st)))
    else:  # duplicate: the same contact listed twice (plus generic ones)
        c = O.RawContact((draw(coord), draw(coord)), unit(draw(ang)), draw(mu_st))
        out = [c, c] + [
            O.RawContact((draw(coord), draw(coord)), unit(draw(ang)), draw(mu_st))
            for _ in range(k - 2)
        ]
    return out


hand_pose_st = st.tuples(coord, coord, ang)
