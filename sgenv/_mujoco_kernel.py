"""The compiled control-period loop of :mod:`sgenv.mujoco_loop` (imported only by it).

Importing this module imports numba; :func:`sgenv.mujoco_loop.compiled_hold` first
makes MuJoCo's shared library visible to numba's linker, which resolves ``mj_step``
by name. Every line mirrors one of :meth:`sgenv.mujoco_sim.MujocoWorld.hold`,
:meth:`~sgenv.mujoco_sim.MujocoWorld._sliding_friction` and the law of
:meth:`sgenv.control.HybridForceVelocityController.law` (or, in :func:`contact_sums`,
of :meth:`~sgenv.mujoco_sim.MujocoWorld.contact_points` and
:meth:`sgenv.sim.SharedGraspSim._assign`), in the same order and with the same
operations (``0.0 + x`` included), so both give the same bits.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def _mj_step(typingctx: Any, model: Any, data: Any) -> Any:
    """``mj_step(m, d)`` of MuJoCo's C API, the pointers given as integers."""
    sig = types.void(types.intp, types.intp)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "mj_step")
        builder.call(fn, [builder.inttoptr(args[0], ptr), builder.inttoptr(args[1], ptr)])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True)
def _sliding_friction(
    object_q: np.ndarray,
    object_v: np.ndarray,
    sensed: np.ndarray,
    pair_dim: np.ndarray,
    corners: np.ndarray,
    pairs: np.ndarray,
    adrs: np.ndarray,
    dims: np.ndarray,
    explicit: np.ndarray,
    previous: np.ndarray,
    reach: float,
    speed: float,
) -> tuple[float, float, float]:
    """MujocoWorld._sliding_friction: ``explicit[j]`` (flag, fx, fy) of this step, from
    ``previous`` (the last step's); returns the wrench at the object's centre."""
    ovx, ovy, ow = object_v[0], object_v[1], object_v[2]
    n = corners.shape[0]
    if abs(ovx) + abs(ovy) + abs(ow) * reach <= speed:
        any_previous = False
        any_one = False
        for j in range(n):
            any_previous = any_previous or previous[j, 0] != 0.0
            any_one = any_one or dims[j] == 1
        if any_previous or any_one:  # no point of the object slips: all cones
            for j in range(n):
                explicit[j, 0] = 0.0
                previous[j, 0] = 0.0
                dims[j] = 3
                pair_dim[pairs[j]] = 3
        return 0.0, 0.0, 0.0
    ox, oy, oa = object_q[0], object_q[1], object_q[2]
    c, s = math.cos(oa), math.sin(oa)
    fx_sum = fy_sum = tau_sum = 0.0
    for j in range(n):
        explicit[j, 0] = 0.0
    for j in range(n):
        mu, lx, ly = corners[j, 0], corners[j, 1], corners[j, 2]
        nx, ny, rnx, rny = corners[j, 3], corners[j, 4], corners[j, 5], corners[j, 6]
        pn, w_m, w_i = corners[j, 7], corners[j, 8], corners[j, 9]
        ux, uy = c * lx - s * ly, s * lx + c * ly
        if (ox + ux) * nx + (oy + uy) * ny > pn:
            continue
        rx, ry = ux - rnx, uy - rny
        slip = (ovy + ow * rx) * nx - (ovx - ow * ry) * ny
        sliding = slip > speed or slip < -speed
        fn = 0.0
        if sliding:
            fn = sensed[adrs[j]]
            arm = ry * ny + rx * nx
            stop = fn * (w_m + arm * arm * w_i)
            if -stop <= slip <= stop:
                sliding = False
            elif previous[j, 0] != 0.0 and (nx * previous[j, 2] - ny * previous[j, 1]) * slip > 0.0:
                sliding = False
        dim = 1 if sliding else 3
        if dims[j] != dim:
            dims[j] = dim
            pair_dim[pairs[j]] = dim
        if not sliding or fn <= 0.0:
            continue
        f = -mu * fn if slip > 0.0 else mu * fn
        fx, fy = -f * ny, f * nx
        explicit[j, 0], explicit[j, 1], explicit[j, 2] = 1.0, fx, fy
        fx_sum += fx
        fy_sum += fy
        tau_sum += rx * fy - ry * fx
    for j in range(n):  # this step's explicit friction is the next step's previous
        previous[j, 0], previous[j, 1], previous[j, 2] = (
            explicit[j, 0],
            explicit[j, 1],
            explicit[j, 2],
        )
    return fx_sum, fy_sum, tau_sum


@njit(cache=True)
def hold_loop(
    model: int,
    data: int,
    steps: int,
    hand_q: np.ndarray,
    hand_f: np.ndarray,
    hand_v: np.ndarray,
    object_q: np.ndarray,
    object_v: np.ndarray,
    row: np.ndarray,
    sensed: np.ndarray,
    pair_dim: np.ndarray,
    corners: np.ndarray,
    pairs: np.ndarray,
    adrs: np.ndarray,
    dims: np.ndarray,
    explicit: np.ndarray,
    previous: np.ndarray,
    motion: np.ndarray,
    law: np.ndarray,
    state: np.ndarray,
    bad: np.ndarray,
    trace: np.ndarray,
) -> int:
    """``steps`` control steps of MujocoWorld.hold; returns the steps done.

    ``state`` (:data:`sgenv.mujoco_loop.STATE_SIZE`) is read and updated in place;
    ``bad`` gets (1, vx, vy, w) of a twist that is not finite (that step not done);
    row k of ``trace``, if it has one, the wrist reading of step k.
    """
    k, m, inertia, wdt = motion[0], motion[1], motion[2], motion[3]
    series, reach, speed, dt = motion[4], motion[5], motion[6], motion[7]
    r00, r01, r02, r10, r11, r12 = law[0], law[1], law[2], law[3], law[4], law[5]
    r20, r21, r22 = law[6], law[7], law[8]
    t0, t1, t2 = law[9], law[10], law[11]
    n_af, L, alpha, kf, limit = int(law[12]), law[13], law[14], law[15], law[16]
    x, y, a = state[0], state[1], state[2]
    rate0, rate1, rate2 = state[3], state[4], state[5]
    last0, last1, last2 = state[6], state[7], state[8]
    ap0, ap1, ap2 = state[9], state[10], state[11]
    push_x, push_y, push_tau = state[12], state[13], state[14]
    have_reading = state[15] != 0.0
    rfx, rfy, rtau = state[16], state[17], state[18]
    have_filtered = state[19] != 0.0
    fl0, fl1, fl2 = state[20], state[21], state[22]
    has_corners = corners.shape[0] > 0
    bad[0] = 0.0
    done = 0
    stepped = False
    tx = ty = ta = tvx = tvy = tw = 0.0
    while done < steps:
        hx, hy, ha = hand_q[0], hand_q[1], hand_q[2]
        if not have_reading:  # wrist_wrench()
            fcx, fcy, tcz = hand_f[0], hand_f[1], hand_f[2]
            fx = m * (rate0 - last0) / wdt - fcx
            fy = m * (rate1 - last1) / wdt - fcy
            tau = inertia * (rate2 - last2) / wdt - tcz
            c, s = math.cos(ha), math.sin(ha)
            rfx, rfy, rtau = c * fx + s * fy, -s * fx + c * fy, tau
        if done < trace.shape[0]:
            trace[done, 0], trace[done, 1], trace[done, 2] = rfx, rfy, rtau
        # the law (HybridForceVelocityController.law)
        if not have_filtered:
            fl0, fl1, fl2 = rfx, rfy, rtau
            have_filtered = True
        else:
            fl0 += alpha * (rfx - fl0)
            fl1 += alpha * (rfy - fl1)
            fl2 += alpha * (rtau - fl2)
        u0, u1, u2 = t0, t1, t2
        if n_af:
            gx, gy, gt = fl0, fl1, fl2 / L
            u0 = kf * (u0 - (r00 * gx + r01 * gy + r02 * gt))
            norm2 = 0.0 + u0 * u0
            if n_af > 1:
                u1 = kf * (u1 - (r10 * gx + r11 * gy + r12 * gt))
                norm2 += u1 * u1
                if n_af > 2:
                    u2 = kf * (u2 - (r20 * gx + r21 * gy + r22 * gt))
                    norm2 += u2 * u2
            if norm2 > limit * limit:
                shrink = limit / math.sqrt(norm2)
                u0 *= shrink
                if n_af > 1:
                    u1 *= shrink
                    if n_af > 2:
                        u2 *= shrink
        vx = 0.0 + r00 * u0 + r10 * u1 + r20 * u2
        vy = 0.0 + r01 * u0 + r11 * u1 + r21 * u2
        vw = 0.0 + r02 * u0 + r12 * u1 + r22 * u2
        w = vw / L
        if (vx - vx) + (vy - vy) + (w - w) != 0.0:  # NaN or inf (finite: 0.0)
            bad[0], bad[1], bad[2], bad[3] = 1.0, vx, vy, w
            break
        # integrate_body_twist(x, y, a, vx, vy, w, dt), term for term
        phi = w * dt
        if abs(phi) < series:
            p, q = dt * (1.0 - phi * phi / 6.0), dt * phi / 2.0
        else:
            p, q = math.sin(phi) / w, (1.0 - math.cos(phi)) / w
        lx, ly = p * vx - q * vy, q * vx + p * vy
        c, s = math.cos(a), math.sin(a)
        nx, ny, na = x + c * lx - s * ly, y + s * lx + c * ly, a + phi
        tvx, tvy, tw = (nx - x) / dt, (ny - y) / dt, (na - a) / dt
        r0, r1, r2 = tvx + k * (x - hx), tvy + k * (y - hy), tw + k * (a - ha)
        last0, last1, last2 = rate0, rate1, rate2
        rate0, rate1, rate2 = r0, r1, r2
        hand_v[0], hand_v[1], hand_v[2] = r0, r1, r2
        sfx = sfy = stau = 0.0
        if has_corners:
            sfx, sfy, stau = _sliding_friction(
                object_q,
                object_v,
                sensed,
                pair_dim,
                corners,
                pairs,
                adrs,
                dims,
                explicit,
                previous,
                reach,
                speed,
            )
        w0, w1, w2 = push_x + sfx, push_y + sfy, -(push_tau + stau)
        if w0 != ap0 or w1 != ap1 or w2 != ap2:
            ap0, ap1, ap2 = w0, w1, w2
            row[0], row[2], row[4] = w0, w1, w2
        _mj_step(model, data)  # type: ignore[call-arg]  # (the intrinsic takes its typing context first)
        push_x = push_y = push_tau = 0.0  # push_object acts for one step
        tx, ty, ta = x, y, a
        stepped = True
        x, y, a = nx, ny, na
        have_reading = False
        done += 1
    state[0], state[1], state[2] = x, y, a
    state[3], state[4], state[5] = rate0, rate1, rate2
    state[6], state[7], state[8] = last0, last1, last2
    state[9], state[10], state[11] = ap0, ap1, ap2
    state[12], state[13], state[14] = push_x, push_y, push_tau
    state[15] = 0.0
    state[19] = 1.0 if have_filtered else 0.0
    state[20], state[21], state[22] = fl0, fl1, fl2
    if stepped:
        state[23] = 1.0
        state[24], state[25], state[26] = tx, ty, ta
        state[27], state[28], state[29] = tvx, tvy, tw
    return done


@njit(cache=True)
def contact_sums(
    geom: np.ndarray,
    pos: np.ndarray,
    frame: np.ndarray,
    dist: np.ndarray,
    efc_address: np.ndarray,
    dim: np.ndarray,
    efc_force: np.ndarray,
    object_geom: np.ndarray,
    body_of: np.ndarray,
    corner_of: np.ndarray,
    explicit: np.ndarray,
    near: np.ndarray,
    radius: float,
    tiny: float,
    margin: float,
    sums: np.ndarray,
    counts: np.ndarray,
) -> tuple[float, float, bool]:
    """MujocoWorld.contact_points and the loop of SharedGraspSim.state that gives each
    point to the nearest contact of the moment, in one pass over ``d.contact``.

    ``object_geom`` flags the object's geoms, ``body_of`` is the body a geom touches
    the object with (a table slab, HAND -1, or -2: none), ``corner_of[g1, g2]`` the
    table corner of a pair (-1: none), ``explicit`` the corners' explicit friction
    (flag, fx, fy) and ``near`` (body, x, y) of each contact of the moment. Row i of
    ``sums`` gets contact i's (force, tangential x, y, weighted x, y, weighted normal x,
    y, weight, penetration) and ``counts[i]`` its points. Returns the unmodeled force,
    the deepest penetration and whether a point was within ``margin`` of a tie (two
    contacts, or a contact and ``radius``): this ``math.hypot`` is the C library's,
    whose last bit may differ from CPython's, so there the caller decides in Python.
    """
    unmodeled = 0.0
    max_pen = 0.0
    for k in range(geom.shape[0]):
        a = efc_address[k]
        if a < 0:  # not a constraint of this step
            continue
        g1, g2 = geom[k, 0], geom[k, 1]
        if object_geom[g2]:
            other, sign = g1, 1.0
        elif object_geom[g1]:
            other, sign = g2, -1.0
        else:
            continue
        body = body_of[other]
        if body == -2:
            continue
        fn = efc_force[a]
        fx = fy = 0.0
        if dim[k] >= 3:
            f1, f2 = efc_force[a + 1], efc_force[a + 2]
            fx = f1 * frame[k, 3] + f2 * frame[k, 6]
            fy = f1 * frame[k, 5] + f2 * frame[k, 8]
        else:  # a sliding table corner (geom2, sign 1): its explicit friction
            j = corner_of[g1, g2]
            if j >= 0 and explicit[j, 0] != 0.0:
                fx, fy = explicit[j, 1], explicit[j, 2]
        px, py = pos[k, 0], pos[k, 2]
        pnx, pny = sign * frame[k, 0], sign * frame[k, 2]
        ffx, ffy = sign * fx, sign * fy
        depth = -dist[k] if dist[k] < 0.0 else 0.0
        if depth > max_pen:
            max_pen = depth
        best, best_d = -1, radius
        for i in range(near.shape[0]):
            if near[i, 0] != body:
                continue
            d = math.hypot(px - near[i, 1], py - near[i, 2])
            if abs(d - best_d) <= margin:
                return 0.0, 0.0, True
            if d <= best_d:
                best, best_d = i, d
        if best < 0:
            unmodeled += fn
            continue
        i = best
        sums[i, 0] += fn
        sums[i, 1] += ffx
        sums[i, 2] += ffy
        weight = fn + tiny
        sums[i, 3] += weight * px
        sums[i, 4] += weight * py
        sums[i, 5] += weight * pnx
        sums[i, 6] += weight * pny
        sums[i, 7] += weight
        if depth > sums[i, 8]:
            sums[i, 8] = depth
        counts[i] += 1
    return unmodeled, max_pen, False
