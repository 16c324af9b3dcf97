"""Contact rows and mode enumeration of the core against the oracles.

Expected values come from tests/oracles.py (LP brute force over every mode
string, docs/method.md §3) and from hand counts (docs/method.md §3: 81 for cube-palm,
27 for the finger scenes).
"""

from __future__ import annotations

import math

import numpy as np
import oracles as O
import pytest
from hypothesis import given, settings
from strategies import both, contact_group, derandomized, hand_pose_st, unit

from planner_service.core.contacts import ContactSystem
from planner_service.core.modes import (
    MAX_CONTACTS_PER_GROUP,
    GroupModes,
    ModeSpace,
    _group_mode_codes,
    enumerate_group_modes,
    enumerate_modes,
)
from planner_service.core.scene import load_scene

# Fixed, derandomised, bounded; no shrinking (it can take minutes on LP-heavy
# tests; a failure still prints the generated example).
HYP = derandomized(25)

TABLE = ["sf", "sl", "sr", "fs", "ls", "rs", "ff", "ll", "rr"]


# ------------------------------------------------------------------ contact rows
@HYP
@given(env=contact_group(), hand=contact_group(kmax=3), pose=hand_pose_st)
def test_contact_rows_and_edges_match_oracle(env, hand, pose):
    core, ref = both(env, hand, pose)
    ne = len(env)
    assert np.allclose(core.env_normal, ref.normal_rows[:ne, :3], atol=1e-12)
    assert np.allclose(core.env_tangent, ref.tangent_rows[:ne, :3], atol=1e-12)
    assert np.allclose(core.hand_normal, ref.normal_rows[ne:, :3], atol=1e-12)
    assert np.allclose(core.hand_tangent, ref.tangent_rows[ne:, :3], atol=1e-12)
    N6, T6 = core.rows_6d()
    assert np.allclose(N6, ref.normal_rows, atol=1e-12) and np.allclose(
        T6, ref.tangent_rows, atol=1e-12
    )
    # edges are directions: compare normalised
    for i in range(ne):
        for k in range(2):
            g = np.asarray(core.env_edges[i][k], float)
            assert np.allclose(g / np.linalg.norm(g), ref.env_edges[i][k], atol=1e-12)
    for j in range(len(hand)):
        for k in range(2):
            g = np.asarray(core.hand_edges[j][k], float)
            assert np.allclose(g / np.linalg.norm(g), ref.hand_edges[j][k], atol=1e-12)


# ------------------------------------------------------------------ enumeration
@settings(HYP, max_examples=18)
@given(env=contact_group(), hand=contact_group(kmax=4), pose=hand_pose_st)
def test_group_enumeration_equals_brute_force(env, hand, pose):
    core, ref = both(env, hand, pose)
    got_e = enumerate_group_modes(core.env_normal, core.env_tangent)
    got_h = enumerate_group_modes(core.hand_normal, core.hand_tangent)
    assert len(set(got_e)) == len(got_e) and len(set(got_h)) == len(got_h)  # no duplicates
    assert set(got_e) == O.brute_force_group_modes(*O.group_rows(ref, "env"))
    assert set(got_h) == O.brute_force_group_modes(*O.group_rows(ref, "hand"))


@settings(HYP, max_examples=9)
@given(env=contact_group(kmax=2), hand=contact_group(kmax=2), pose=hand_pose_st)
def test_full_enumeration_equals_6d_brute_force(env, hand, pose):
    # Brute force over strings of the full 6-D system V = [v_O; v_H] — no product
    # decomposition — checks the core's product shortcut.
    core, ref = both(env, hand, pose)
    got = enumerate_modes(core)
    assert len(set(got)) == len(got)
    assert set(got) == O.brute_force_modes(ref.normal_rows, ref.tangent_rows, ref.n_env)


def test_hand_counts_tilted_table_and_rotated_hand():
    # A table tilted by 0.4 rad with two corners and a palm with two contacts on a
    # hand rotated by 1.1 rad: the same 9 × 9 structure as cube-palm (docs/method.md §3),
    # since the rows are only rotated.
    t = 0.4
    n = (-math.sin(t), math.cos(t))
    d = np.array([math.cos(t), math.sin(t)])
    env = [O.RawContact(tuple(0.03 * d), n, 0.3), O.RawContact(tuple(-0.03 * d), n, 0.3)]
    hand = [
        O.RawContact((0.02, 0.0), (0.0, -1.0), 1.0),
        O.RawContact((-0.02, 0.0), (0.0, -1.0), 1.0),
    ]
    core, _ = both(env, hand, (0.05, 0.1, 1.1))
    assert set(enumerate_modes(core)) == {a + b for a in TABLE for b in TABLE}


def test_floor_wall_hand_count():
    # see tests/test_oracles.py::test_floor_and_wall_seven_modes for the derivation
    env = [O.RawContact((0.0, 0.0), (0.0, 1.0), 0.3), O.RawContact((0.0, 0.04), (1.0, 0.0), 0.3)]
    hand = [O.RawContact((0.0, 0.0), (-1.0, 0.0), 0.5)]
    core, _ = both(env, hand, (0.05, 0.08, 0.0))
    assert set(enumerate_group_modes(core.env_normal, core.env_tangent)) == {
        "sl",
        "fs",
        "ls",
        "rs",
        "ff",
        "lf",
        "rf",
    }
    assert set(enumerate_modes(core)) == {
        a + b for a in ["sl", "fs", "ls", "rs", "ff", "lf", "rf"] for b in "flr"
    }


def test_three_collinear_table_contacts_hand_count():
    # Three corners on the table line y = 0, normals (0,1): a_i = (0, 1, x_i/L),
    # all tangents (−1, 0, 0).
    # * two active forces v_y = ω = 0, hence the third is active too;
    # * the middle one alone is impossible: a_2 = 0.6 a_1 + 0.4 a_3, so a_1·v > 0 and
    #   a_3·v > 0 force a_2·v > 0;
    # * an outer one alone (rotate about it): its tangent −v_x is free: 2 × 3 = 6;
    # * all three active: v = (v_x, 0, 0), equal tangents: fff lll rrr.  Total 9.
    env = [O.RawContact((x, 0.0), (0.0, 1.0), 0.3) for x in (0.05, 0.01, -0.05)]
    hand = [O.RawContact((0.0, 0.0), (0.0, -1.0), 1.0)]
    core, ref = both(env, hand, (0.0, 0.1, 0.0))
    expected = {"fss", "lss", "rss", "ssf", "ssl", "ssr", "fff", "lll", "rrr"}
    assert O.brute_force_group_modes(*O.group_rows(ref, "env")) == expected
    assert set(enumerate_group_modes(core.env_normal, core.env_tangent)) == expected


@pytest.mark.parametrize(
    "name,count",
    [("cube-palm", 81), ("finger-slide", 27), ("finger-pivot", 27), ("step-crawl", 27)],
)
def test_bundled_scene_counts(name, count):
    sys_ = ContactSystem.from_scene(load_scene(name))
    modes = enumerate_modes(sys_)
    assert len(modes) == count == len(set(modes))
    expected_h = set(TABLE) if name == "cube-palm" else {"f", "l", "r"}
    assert set(modes) == {a + b for a in TABLE for b in expected_h}


# ------------------------------------------------------------------ group size limit
def _fan_rows(k):
    """Rows of k contacts with distinct normals (a fan around (0, 1)): any k works."""
    env = [O.RawContact((0.001 * i, 0.0), unit(math.pi / 2 + 0.01 * i), 0.3) for i in range(k)]
    core, _ = both(env, [O.RawContact((0.0, 0.0), (0.0, -1.0), 1.0)], (0.0, 0.1, 0.0))
    return core


@pytest.mark.parametrize("k", [MAX_CONTACTS_PER_GROUP + 1, 63, 64])
@pytest.mark.parametrize("api", ["enumerate", "build", "space"])
def test_too_many_contacts_in_a_group_is_a_clear_error(api, k):
    # One over the bound, then 63 and 64 (where 1 << k used to overflow): refused
    # before any allocation with an error naming the limit, never a crash or a
    # wrong answer.
    core = _fan_rows(k)
    with pytest.raises(
        ValueError,
        match=rf"{k} contacts in one group.*MAX_CONTACTS_PER_GROUP = {MAX_CONTACTS_PER_GROUP}",
    ):
        if api == "enumerate":
            enumerate_group_modes(core.env_normal, core.env_tangent)
        elif api == "build":
            GroupModes.build(core.env_normal, core.env_tangent, core.env_edges)
        else:
            _ = ModeSpace(core).modes


def test_compiled_enumeration_refuses_too_many_contacts():
    # The compiled kernel checks the size itself too (a ValueError, not memory corruption).
    core = _fan_rows(64)
    with pytest.raises(ValueError, match="MAX_CONTACTS_PER_GROUP"):
        _group_mode_codes(core.env_normal, core.env_tangent, MAX_CONTACTS_PER_GROUP, 1e-9)


@pytest.mark.parametrize(
    "normal,tangent,field",
    [
        (np.zeros((3, 3)), np.zeros((2, 3)), "tangent_rows"),
        (np.zeros((3, 2)), np.zeros((3, 2)), "normal_rows"),
        (np.zeros(3), np.zeros(3), "normal_rows"),
    ],
)
def test_mismatched_group_rows_are_a_clear_error(normal, tangent, field):
    with pytest.raises(ValueError, match=f"mode enumeration: {field}: expected shape"):
        enumerate_group_modes(normal, tangent)


def _random_group(k, seed):
    """k contacts on the 5 mm / 5° grid with normals within 60° of up (so that the
    object can move in many ways), seeded."""
    rng = np.random.default_rng(seed)
    return [
        O.RawContact(
            (0.005 * int(rng.integers(-20, 21)), 0.005 * int(rng.integers(-20, 21))),
            unit(math.pi / 2 + int(rng.integers(-12, 13)) * math.pi / 36),
            0.5,
        )
        for _ in range(k)
    ]


@pytest.mark.parametrize("geometry", ["random-0", "random-2", "collinear"])
def test_enumeration_at_the_size_limit_equals_brute_force(geometry):
    # MAX_CONTACTS_PER_GROUP contacts in the environment group, against one LP per
    # string prefix (tests/oracles.py); about a second each.
    k = MAX_CONTACTS_PER_GROUP
    if geometry == "collinear":
        env = [O.RawContact((0.01 * i - 0.035, 0.0), (0.0, 1.0), 0.3) for i in range(k)]
    else:
        env = _random_group(k, int(geometry.split("-")[1]))
    core, ref = both(env, [O.RawContact((0.0, 0.0), (0.0, -1.0), 1.0)], (0.0, 0.1, 0.0))
    got = enumerate_group_modes(core.env_normal, core.env_tangent)
    assert len(got) == len(set(got))
    assert set(got) == O.brute_force_group_modes(*O.group_rows(ref, "env"))
