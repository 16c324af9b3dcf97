"""F-feasibility and the geometric stability margin Φ_g (docs/method.md §5).

Expected values: LP tests of C_e ∩ C_h ≠ {0}, the slow Φ_g oracle in
tests/oracles.py (support enumeration + facet enumeration), hand calculations,
the paper's count (13 of 81 for cube-palm) and the public check value of docs/method.md §5,
and symmetry (rigid motion of the world frame, mirroring x -> −x).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import oracles as O
import pytest
from hypothesis import given
from strategies import contact_group, core_system, derandomized, hand_pose_st

from planner_service.core.modes import ModeSpace
from planner_service.core.planner import mode_table
from planner_service.core.scene import load_scene, scene_from_dict, scene_to_dict
from planner_service.core.wrench_stamping import ModeAnalysis

HYP = derandomized(15)
#: Φ_g agreement between the core and the oracle (both exact up to round-off).
PHI_TOL = 1e-7
L = 0.15
SWAP = str.maketrans("lr", "rl")


def table(name):
    return {r["mode"]: r for r in mode_table(load_scene(name)).to_dict()["modes"]}


def table_of_dict(d):
    return {r["mode"]: r for r in mode_table(scene_from_dict(d)).to_dict()["modes"]}


def scene_dict(name):
    d = scene_to_dict(load_scene(name))
    d.pop("object", None)  # transformed scenes need no box (analysis only)
    return d


# ------------------------------------------------------------------ paper / published values
def test_cube_palm_13_of_81_f_feasible_all_positive():
    t = table("cube-palm")
    assert len(t) == 81
    feas = [m for m, r in t.items() if r["f_feasible"]]
    assert len(feas) == 13
    assert all(t[m]["phi_g"] > 0 for m in feas)
    assert all(t[m]["phi_g"] == 0.0 for m in t if m not in feas)


def test_public_value_finger_llf():
    # The check value published with the method's reference definitions (docs/method.md §5).
    assert table("finger-slide")["llf"]["phi_g"] == pytest.approx(0.1270225748, abs=1e-9)


@pytest.mark.parametrize(
    "h,mu_e,mu_h,length",
    [
        (0.1, 0.3, 1.0, 0.15),  # the public check itself
        (0.05, 0.5, 1.2, 0.1),
        (0.12, 0.2, 0.6, 0.2),
        (0.1, 0.3, 0.35, 0.15),  # here the hand cone's facet is the nearer one
    ],
)
def test_phi_g_finger_llf_closed_form(h, mu_e, mu_h, length):
    # Finger on top of a block with corners (±w/2, 0), contact at H's origin, hand at
    # (0, h); derivation in docs/method.md §5 (worked check). In llf both corners
    # keep their right edge (μ_e, 1); in H, scaled, corner x has torque
    # (x + h μ_e)/L. With h μ_e < w/2 the torques have opposite signs, so C_e (a fan)
    # crosses the plane τ = 0 along E = (μ_e, 1, 0), inside C_h = fan (±μ_h, 1, 0):
    # C_m is the ray E. σ(C_e, C_m): in-plane angle from the corner −w/2's edge to E,
    # atan((w/2 − h μ_e)/(L √(1 + μ_e²))); σ(C_h, C_m) = atan μ_h − atan μ_e.
    w = 0.1
    d = scene_dict("finger-slide")
    d["hand"]["position"] = [0.0, h]
    d["characteristic_length"] = length
    for c in d["contacts"]["environment"]:
        c["friction"] = mu_e
    d["contacts"]["hand"][0]["friction"] = mu_h
    expected = min(
        math.atan((w / 2 - h * mu_e) / (length * math.sqrt(1 + mu_e**2))),
        math.atan(mu_h) - math.atan(mu_e),
    )
    assert table_of_dict(d)["llf"]["phi_g"] == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("name", ["cube-palm", "finger-slide", "finger-pivot", "step-crawl"])
def test_bundled_scenes_f_feasibility_and_phi_g_equal_oracles(name):
    t = table(name)
    ref = O.oracle_system_from_dict(scene_to_dict(load_scene(name)))
    for m, r in t.items():
        Ge, Gh = O.mode_edges(ref, m)
        feas = O.lp_f_feasible(Ge, Gh)
        assert r["f_feasible"] == feas, m
        if feas:
            assert r["phi_g"] == pytest.approx(O.phi_g_oracle(Ge, Gh), abs=PHI_TOL), m


# ------------------------------------------------------------------ hand calculations
def facing(mu_e, mu_h, h):
    return {
        "name": "facing",
        "characteristic_length": L,
        "hand": {"position": [0.0, h], "angle": 0.0},
        "contacts": {
            "environment": [{"position": [0.0, 0.0], "normal": [0.0, 1.0], "friction": mu_e}],
            "hand": [{"position": [0.0, 0.0], "normal": [0.0, -1.0], "friction": mu_h}],
        },
    }


@pytest.mark.parametrize("mu_e,mu_h,h", [(0.3, 1.0, 0.1), (0.8, 0.2, 0.05), (0.5, 0.6, 0.02)])
def test_phi_g_facing_contacts_by_hand(mu_e, mu_h, h):
    # Derivation in tests/test_oracles.py::test_phi_g_facing_contacts_hand_calculation:
    # C_m is the ray (0,1,0); Φ_g = min(atan μ_h, atan(μ_e √(1+(h/L)²))).
    t = table_of_dict(facing(mu_e, mu_h, h))
    assert t["ff"]["f_feasible"]
    assert t["ff"]["phi_g"] == pytest.approx(
        min(math.atan(mu_h), math.atan(mu_e * math.sqrt(1 + (h / L) ** 2))), abs=1e-9
    )
    # a sliding mode puts a single edge off the other cone's plane: infeasible
    assert not t["fl"]["f_feasible"] and not t["lf"]["f_feasible"]


@pytest.mark.parametrize("mu_e,mu_h", [(0.5, 0.6), (0.9, 0.3)])
def test_phi_g_coplanar_fans_equality_rule_by_hand(mu_e, mu_h):
    # h = 0: C_m is the narrower fan = one of the cones; docs/method.md §5's rule keeps only
    # the wider cone's σ: atan(μ_wide) + atan(μ_narrow).  (Without the rule: 0.)
    t = table_of_dict(facing(mu_e, mu_h, 0.0))
    assert t["ff"]["phi_g"] == pytest.approx(math.atan(mu_e) + math.atan(mu_h), abs=1e-9)


def test_phi_g_finger_fff_by_hand():
    # Derivation in tests/test_oracles.py::test_phi_g_finger_fff_hand_calculation.
    mu, h, w = 0.3, 0.1, 0.1
    top = math.asin((h * mu + w / 2) / math.sqrt((h * h + w * w / 4 + L * L) * (1 + mu * mu)))
    side = math.asin(2 * mu / (1 + mu * mu))
    assert table("finger-slide")["fff"]["phi_g"] == pytest.approx(
        min(top, side, math.pi / 4 + math.atan(mu)), abs=1e-9
    )


# ------------------------------------------------------------------ random geometry
def oracle_applicable(Ge, Gh):
    """The slow oracle handles pointed cones and C_m not equal to both cones."""
    Gm = O.intersection_generators(Ge, Gh)
    if not (O.is_pointed(Ge) and O.is_pointed(Gh) and O.is_pointed(Gm)):
        return False
    return not (O.lp_cones_equal(Gm, Ge) and O.lp_cones_equal(Gm, Gh))


@HYP
@given(env=contact_group(kmax=3), hand=contact_group(kmax=2), pose=hand_pose_st)
def test_random_f_feasibility_and_phi_g_equal_oracle(env, hand, pose):
    core = core_system(env, hand, pose)
    ref = O.oracle_system(env, hand, pose)
    a = ModeAnalysis(ModeSpace(core))
    feas = set(a.f_feasible)
    for m in a.space.modes:
        Ge, Gh = O.mode_edges(ref, m)
        assert (m in feas) == O.lp_f_feasible(Ge, Gh), m
        if m in feas and oracle_applicable(Ge, Gh):
            assert a.phi_g[m] == pytest.approx(O.phi_g_oracle(Ge, Gh), abs=PHI_TOL), m


# ------------------------------------------------------------------ symmetry
def rigid_motion(d, alpha, q):
    """Move the world frame: env contacts and the hand pose transform together;
    hand-frame data are untouched."""
    d = copy.deepcopy(d)
    R = O.rot(alpha)
    for c in d["contacts"]["environment"]:
        c["position"] = (R @ np.array(c["position"]) + q).tolist()
        c["normal"] = (R @ np.array(c["normal"])).tolist()
    d["hand"]["position"] = (R @ np.array(d["hand"]["position"]) + q).tolist()
    d["hand"]["angle"] = d["hand"]["angle"] + alpha
    return d


def mirror(d, reverse_order=False):
    """x -> −x: env data mirrored in W; the hand frame becomes (M p, −θ) and its
    contacts are mirrored in H (M R(θ) M = R(−θ)).  Left and right swap."""
    d = copy.deepcopy(d)
    M = np.diag([-1.0, 1.0])
    for c in d["contacts"]["environment"] + d["contacts"]["hand"]:
        c["position"] = (M @ np.array(c["position"])).tolist()
        c["normal"] = (M @ np.array(c["normal"])).tolist()
    d["hand"]["position"] = (M @ np.array(d["hand"]["position"])).tolist()
    d["hand"]["angle"] = -d["hand"]["angle"]
    if reverse_order:
        d["contacts"]["environment"].reverse()
        d["contacts"]["hand"].reverse()
    return d


@pytest.mark.parametrize("name", ["cube-palm", "step-crawl"])
@pytest.mark.parametrize(
    "alpha,q", [(0.7, (0.3, -0.2)), (-2.5, (-1.0, 0.4)), (math.pi, (0.0, 0.0))]
)
def test_phi_g_invariant_under_rigid_motion(name, alpha, q):
    d = scene_dict(name)
    t0 = table_of_dict(d)
    t1 = table_of_dict(rigid_motion(d, alpha, np.array(q)))
    assert set(t0) == set(t1)
    for m in t0:
        assert t1[m]["f_feasible"] == t0[m]["f_feasible"], m
        assert t1[m]["phi_g"] == pytest.approx(t0[m]["phi_g"], abs=1e-9), m


def tilted_scene():
    # an asymmetric scene: tilted table, rotated hand with two contacts, mixed μ
    t = 0.3
    n = [-math.sin(t), math.cos(t)]
    dvec = np.array([math.cos(t), math.sin(t)])
    return {
        "name": "tilted",
        "characteristic_length": L,
        "hand": {"position": [0.01, 0.06], "angle": 0.4},
        "contacts": {
            "environment": [
                {"position": (0.03 * dvec).tolist(), "normal": n, "friction": 0.4},
                {"position": (-0.02 * dvec).tolist(), "normal": n, "friction": 0.6},
            ],
            "hand": [
                {"position": [0.02, 0.0], "normal": [0.0, -1.0], "friction": 0.9},
                {"position": [-0.01, 0.005], "normal": [0.2, -0.98], "friction": 1.3},
            ],
        },
    }


@pytest.mark.parametrize("which", ["tilted", "cube-palm", "step-crawl"])
def test_phi_g_symmetric_under_mirroring(which):
    # Keeping the contact order, mode m maps to m with l <-> r swapped.
    d = tilted_scene() if which == "tilted" else scene_dict(which)
    t0 = table_of_dict(d)
    t1 = table_of_dict(mirror(d))
    assert {m.translate(SWAP) for m in t0} == set(t1)
    assert sum(r["f_feasible"] for r in t0.values()) > 0
    for m, r in t0.items():
        mm = m.translate(SWAP)
        assert t1[mm]["f_feasible"] == r["f_feasible"], m
        assert t1[mm]["phi_g"] == pytest.approx(r["phi_g"], abs=1e-9), m


def test_cube_palm_is_its_own_mirror_image():
    # cube-palm mirrored with the contact order reversed in each group is cube-palm
    # again, so Φ_g(m) = Φ_g(m') with m' = reverse each group, then swap l <-> r.
    t = table("cube-palm")
    for m, r in t.items():
        mm = (m[1] + m[0] + m[3] + m[2]).translate(SWAP)
        assert t[mm]["f_feasible"] == r["f_feasible"]
        assert t[mm]["phi_g"] == pytest.approx(r["phi_g"], abs=1e-9), m
