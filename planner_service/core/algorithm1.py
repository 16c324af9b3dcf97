"""Algorithm 1's compiled work on a scene in one call (docs/method.md §5–7).

:func:`_select_pass` runs, on the contact rows of a scene, what a cold
:func:`~planner_service.core.wrench_stamping.shared_grasping_control` runs kernel by
kernel: the modes and cones of both groups
(:func:`~planner_service.core.modes._group_data`), F-feasibility, ``C_m`` and Φ_g of
every mode (:func:`~planner_service.core.batch._analyze`), Procedure WrenchStamping up
to the choice of force (:func:`~planner_service.core.batch._stamp_modes`) and the
first pass of that choice (:func:`~planner_service.core.force_choice._pending_projections`).
The same kernels, called in the same order on the same arrays, so the answers are
the same bits; what one call saves is Python between them. Each kernel call from Python
converts its arguments and its results, and a result is about 15 arrays and
NamedTuples per group of structures: about 60 Python objects per selection. This call
returns only the dozen arrays a :class:`~planner_service.core.wrench_stamping.Selection`
is built from. The cones themselves stay inside it; a caller that wants them (the
per-mode API, the caches of a scene seen again) uses the kernel-by-kernel path.

:func:`_select_pass_hand` is the same pass with the hand group given (its modes and
cones depend on the hand rows only, which a pose change leaves as they are: a replan
after the hand moved reuses a kept
:class:`~planner_service.core.modes.GroupModes`); both run :func:`_select_groups`
after the enumeration.

Not here: goals of more than :data:`~planner_service.core.batch.MAX_KERNEL_GOAL_ROWS`
rows, whose reachability Python decides per mode, and the choice of force's angles
(numpy's ``arctan2`` between the passes, :mod:`planner_service.core.force_choice`).
"""

from __future__ import annotations

import numpy as np

from planner_service.core._jit import kernel
from planner_service.core.batch import REACH_UNKNOWN, _analyze, _stamp_modes
from planner_service.core.cones import PackedCones
from planner_service.core.force_choice import _pending_projections
from planner_service.core.modes import _F, GroupData, GroupRows, _group_data


@kernel
def _all_fixed_index(codes: np.ndarray) -> int:
    """The row of ``codes`` (a group's sorted, distinct mode codes) that is all ``f``;
    -1 if none (the enumeration always makes one: ``v = 0``)."""
    for i in range(codes.shape[0]):
        fixed = True
        for j in range(codes.shape[1]):
            if codes[i, j] != _F:
                fixed = False
                break
        if fixed:
            return i
    return -1


@kernel
def _select_pass(
    env_normal: np.ndarray,
    env_tangent: np.ndarray,
    env_edges: np.ndarray,
    hand_normal: np.ndarray,
    hand_tangent: np.ndarray,
    hand_edges: np.ndarray,
    G: np.ndarray,
    b: np.ndarray,
    max_contacts: int,
    tol: float,
    rank_tol: float,
    eigen_tol: float,
    zero_velocity_tol: float,
) -> tuple[np.ndarray, ...]:
    """Modes, Φ_g and WrenchStamping (up to the choice of force) of every mode of a
    scene, with every mode asked for (module docstring).

    Parameters
    ----------
    env_normal, env_tangent, hand_normal, hand_tangent : np.ndarray
        (k, 3) scaled contact rows of each group
        (:class:`~planner_service.core.contacts.ContactSystem`), ``k <= max_contacts``.
    env_edges, hand_edges : np.ndarray
        (k, 2, 3) friction-edge wrenches (left, right).
    G, b : np.ndarray
        The scaled goal, at most :data:`~planner_service.core.batch.MAX_KERNEL_GOAL_ROWS` rows.
    max_contacts : int
    tol, rank_tol, eigen_tol, zero_velocity_tol : float
        The thresholds of the kernels called.

    Returns
    -------
    tuple of np.ndarray
        The environment and hand mode codes; Φ_g of every mode (``Analysis.phi_g``);
        the ``status``, ``n_av``, ``R_a``, ``omega_av`` and ``compatible_offsets`` of
        :class:`~planner_service.core.batch.Stamps`; and the four results of
        :func:`~planner_service.core.force_choice._pending_projections` (``offsets``,
        ``kinds``, ``vectors``, ``has_hint``).
    """
    env = _group_data(GroupRows(env_normal, env_tangent, env_edges), max_contacts, tol)
    hand = _group_data(GroupRows(hand_normal, hand_tangent, hand_edges), max_contacts, tol)
    return _select_groups(
        env,
        hand,
        env_normal,
        env_tangent,
        hand_normal,
        hand_tangent,
        G,
        b,
        tol,
        rank_tol,
        eigen_tol,
        zero_velocity_tol,
    )


@kernel
def _select_groups(
    env: GroupData,
    hand: GroupData,
    env_normal: np.ndarray,
    env_tangent: np.ndarray,
    hand_normal: np.ndarray,
    hand_tangent: np.ndarray,
    G: np.ndarray,
    b: np.ndarray,
    tol: float,
    rank_tol: float,
    eigen_tol: float,
    zero_velocity_tol: float,
) -> tuple[np.ndarray, ...]:
    """:func:`_select_pass` from the two groups' :class:`~planner_service.core.modes.GroupData`
    (everything after the enumeration; the same returns)."""
    env_af = _all_fixed_index(env.codes)
    hand_af = _all_fixed_index(hand.codes)
    analysis = _analyze(env.wrench_cones, hand.wrench_cones, env_af, hand_af, tol)
    n = analysis.feasible.shape[0]
    nh = hand.codes.shape[0]
    st = _stamp_modes(
        env.faces,
        hand.faces,
        env.codes,
        hand.codes,
        env_normal,
        env_tangent,
        hand_normal,
        hand_tangent,
        analysis,
        env_af * nh + hand_af,
        G,
        b,
        np.ones(n, np.bool_),
        np.full(n, REACH_UNKNOWN, np.int8),
        tol,
        rank_tol,
        eigen_tol,
        zero_velocity_tol,
    )
    cones = analysis.mode_cones
    offsets, kinds, vectors, has_hint = _pending_projections(
        st.status,
        st.n_av,
        st.R_a,
        st.compatible,
        st.compatible_offsets,
        analysis.slot,
        cones.rays,
        cones.lineality,
        cones.offsets,
        tol,
    )
    return (
        env.codes,
        hand.codes,
        analysis.phi_g,
        st.status,
        st.n_av,
        st.R_a,
        st.omega_av,
        st.compatible_offsets,
        offsets,
        kinds,
        vectors,
        has_hint,
    )


@kernel
def _select_pass_hand(
    env_normal: np.ndarray,
    env_tangent: np.ndarray,
    env_edges: np.ndarray,
    hand_normal: np.ndarray,
    hand_tangent: np.ndarray,
    hand_codes: np.ndarray,
    hw_rays, hw_lineality, hw_facets, hw_span, hw_complement, hw_offsets,
    hf_rays, hf_lineality, hf_facets, hf_span, hf_complement, hf_offsets,
    G: np.ndarray,
    b: np.ndarray,
    max_contacts: int,
    tol: float,
    rank_tol: float,
    eigen_tol: float,
    zero_velocity_tol: float,
) -> tuple[np.ndarray, ...]:  # fmt: skip
    """:func:`_select_pass` with the hand group given (its codes, packed wrench cones and
    packed faces, as arrays: a :class:`~planner_service.core.modes.GroupModes` kept from
    an earlier request on the same hand rows, which :func:`_group_data` would compute
    again bit for bit): a replan after a pose change enumerates the environment group only."""
    env = _group_data(GroupRows(env_normal, env_tangent, env_edges), max_contacts, tol)
    hand = GroupData(
        hand_codes,
        PackedCones(hw_rays, hw_lineality, hw_facets, hw_span, hw_complement, hw_offsets),
        PackedCones(hf_rays, hf_lineality, hf_facets, hf_span, hf_complement, hf_offsets),
    )
    return _select_groups(
        env,
        hand,
        env_normal,
        env_tangent,
        hand_normal,
        hand_tangent,
        G,
        b,
        tol,
        rank_tol,
        eigen_tol,
        zero_velocity_tol,
    )
