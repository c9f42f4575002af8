"""Compiled (numba) kernels of the world model, bit for bit equal to its numpy code.

:class:`sim_bus.world.World` runs its sensing, motion and evaluation terms through
these kernels, one world per iteration of a parallel loop, with the semantics of
:mod:`sim_bus.world.sensing` and :mod:`sim_bus.world.motion`; the numpy code is
:class:`sim_bus.world.ReferenceWorld`.  The simulators and the trainer spend most of their time there.

Bit for bit, not merely close: the shipped tables come from the numpy code, and a
last-bit difference in a distance changes a contact some thousands of cycles
later, and then the whole training stream.  So:

* every transcendental function (``arctan2`` for sectors, ``exp`` for edge rays
  and displacements) is numpy's, computed by the caller exactly as the numpy
  code computes it: numpy may evaluate them with SIMD routines of its own (with
  AVX-512 a compiled ``atan2`` gives a different last bit for ~7 % of the
  arguments).  Where a compiled ``atan2`` is numpy's bit for bit (both call the C
  library's, checked once: :func:`atan2_matches_numpy`), the sensing kernels take
  the bearings themselves, and only those they read;
* a complex product is written out as numpy's SIMD loop computes it, with a
  fused multiply-add (:func:`_fma`): ``re = fma(ar, br, -(ai*bi))``,
  ``im = fma(ar, bi, ai*br)``;
* ``abs`` of a complex number is numpy's SIMD ``hypot``:
  ``max * sqrt(fma(r, r, 1))`` with ``r = min / max`` (:func:`cabs`), not libm's;
* sums run in numpy's order (slab by slab over a non-contiguous axis; numpy's
  pairwise blocks over a contiguous one, :func:`_pairwise8`);
* numba compiles without ``fastmath``, so LLVM contracts nothing else into FMAs.
* a distance that no threshold and no minimum can need is not computed: the motion takes a
  robot pair's distances only at its nearest trajectory point (unless some pair can come within
  touching distance), and a static object's clearances only if it can be the nearest or be
  touched along the trajectory; each decided from squared distances or the distance travelled,
  with margins far above rounding.

The equality is tested (``tests/test_compiled_world.py``) on random batches with
walls, discs, contacts, arrivals, inactive and silent robots, and on whole
training runs.  One documented difference: a batch of at most ``dense_robots``
robots computes the wall reflections of every robot in numpy, the kernels only
those of robots near a wall line (as numpy does for larger batches); the two
differ only where a robot's distance to a wall line is within rounding of
``obstacle_range``.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
from collections.abc import Iterator

# The parallel kernels run on numba's OpenMP layer when there is one.  libgomp's default wait
# policy spins for a while at every barrier; on a machine whose cores other processes keep busy
# a spinning thread holds its core while the thread it waits for is not scheduled, and one
# launch of a kernel then costs milliseconds instead of microseconds.  Threads that sleep at the
# barrier are woken by the kernel's next launch within microseconds.  Read by libgomp when numba
# loads it (the first parallel launch); a value already set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange
from numba.core import types
from numba.extending import intrinsic

_INF = math.inf
_SECTOR = 2.0 * math.pi / 8  # encoding.SECTOR


@contextlib.contextmanager
def threads_for(n_worlds: int) -> Iterator[None]:
    """Run the parallel kernels on at most ``n_worlds`` threads: they take one world per iteration, so
    more threads than worlds only idle, and waking them costs milliseconds on a busy machine (results
    do not depend on the thread count)."""
    n = numba.get_num_threads()
    if n_worlds >= n:
        yield
        return
    numba.set_num_threads(max(1, n_worlds))
    try:
        yield
    finally:
        numba.set_num_threads(n)


@intrinsic
def _fma(typingctx, a, b, c):
    """Fused multiply-add ``a*b + c`` (one rounding), as numpy's SIMD loops use it."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        f = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(f, args)

    return sig, codegen


@njit(cache=True, inline="always")
def cmul_re(ar, ai, br, bi):
    """Real part of (ar + i ai)(br + i bi), as numpy computes it."""
    return _fma(ar, br, -(ai * bi))


@njit(cache=True, inline="always")
def cmul_im(ar, ai, br, bi):
    """Imaginary part of (ar + i ai)(br + i bi), as numpy computes it."""
    return _fma(ar, bi, ai * br)


@njit(cache=True, inline="always")
def cabs(re, im):
    """``abs(re + i im)`` as numpy's SIMD loop computes it."""
    re = abs(re)
    im = abs(im)
    if math.isinf(re) or math.isinf(im):
        return _INF
    if math.isnan(re) or math.isnan(im):
        return math.nan
    big = re if re >= im else im
    small = im if im <= re else re
    if big == 0.0:
        return math.sqrt(1.0) * big
    r = small / big
    return math.sqrt(_fma(r, r, 1.0)) * big


@njit(cache=True, inline="always")
def _beyond(re, im, limit):
    """Is :func:`cabs` ``(re, im)`` surely greater than ``limit`` >= 0?  Decided from the squared
    length with a margin far above rounding, without the division and root; False: cannot tell."""
    q = re * re + im * im
    return q > limit * limit * (1.0 + 1e-9) + 1e-300


@njit(cache=True, inline="always")
def _npmax(a, b):
    """``np.maximum`` of two floats (NaN propagates)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@njit(cache=True, inline="always")
def _npmin(a, b):
    """``np.minimum`` of two floats (NaN propagates)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


@njit(cache=True, inline="always")
def _sector(angle):
    """``encoding.sectors_of_angles`` of one body-frame angle."""
    return np.int64(math.floor(angle / _SECTOR + 0.5)) % 8


@njit(cache=True)
def _pairwise8(v, n):
    """numpy's sum of ``v[:n]`` along a contiguous axis (its pairwise blocks; n <= 128, beyond
    which numpy splits the sum in halves: callers check)."""
    if n < 8:
        res = -0.0
        for k in range(n):
            res += v[k]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]
    k = 8
    while k < n - (n % 8):
        r0 += v[k]
        r1 += v[k + 1]
        r2 += v[k + 2]
        r3 += v[k + 3]
        r4 += v[k + 4]
        r5 += v[k + 5]
        r6 += v[k + 6]
        r7 += v[k + 7]
        k += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while k < n:
        res += v[k]
        k += 1
    return res


# --- sensing ---------------------------------------------------------------------


@njit(cache=True)
def _sense_world(
    w,
    z,
    act,
    transmitting,
    bearing,
    heading,
    motion_dir,
    speed,
    robot_id,
    comm_range,
    obstacle_range,
    range2,
    rad2,
    obst_z,
    obst_radius,
    obst_mask,
    obst_bearing,
    wall_a,
    wall_ab,
    wall_inv_l2,
    wall_add,
    wall_mask,
    edges,
    own_atan,
    kind,
    sender,
    sender_id,
    code,
    speed_out,
    distance,
    side,
    rar,
    rai,
    best_d,
    best_j,
    wall_cand,
    disc_cand,
    o_dist,
    o_sec,
):
    """World ``w`` of :func:`sense`, with scratch arrays of the caller (written before read).
    ``own_atan``: the bearings are computed here, of the pairs and discs that need them (``bearing``
    and ``obst_bearing`` unread)."""
    R = z.shape[0]
    NO = obst_z.shape[0]
    NW = wall_a.shape[0]
    for i in range(R):
        zr, zi = z[i, w].real, z[i, w].imag
        for n in range(NW):
            ar = wall_a[n, w].real - zr
            ai = wall_a[n, w].imag - zi
            rar[i, n] = ar
            rai[i, n] = ai
            s = cmul_im(wall_ab[n, w].real, -wall_ab[n, w].imag, ar, ai)
            side[i, n] = s * (1.0 if wall_mask[n, w] else 0.0)
    for i in range(R):
        zir, zii = z[i, w].real, z[i, w].imag
        for k in range(8):
            best_d[k] = _INF
            best_j[k] = -1
        if act[i, w]:
            for j in range(R):
                if j == i or not act[j, w] or not transmitting[j, w]:
                    continue
                dzr = z[j, w].real - zir
                dzi = z[j, w].imag - zii
                if _beyond(dzr, dzi, comm_range):
                    continue
                dist = cabs(dzr, dzi)
                if not dist <= comm_range:
                    continue
                # only a sender nearer than the channel's nearest so far can win it: the lines of
                # sight of the others need no test (the same winners, fewer tests)
                if own_atan:
                    k = _sector(math.atan2(dzi, dzr) - heading[i, w])
                else:
                    k = _sector(bearing[i, j, w] - heading[i, w])
                if not dist < best_d[k]:
                    continue
                d2 = dist * dist
                blocked = False
                for lb in range(R + NO):
                    if lb == i or lb == j:
                        continue
                    r2 = rad2[lb, w]
                    if r2 == 0.0:  # not a body (inactive robot, masked disc): across < 0 never holds
                        continue
                    if lb < R:
                        br_, bi_ = z[lb, w].real - zir, z[lb, w].imag - zii
                    else:
                        br_ = obst_z[lb - R, w].real - zir
                        bi_ = obst_z[lb - R, w].imag - zii
                    along = cmul_re(br_, bi_, dzr, -dzi)
                    across = cmul_im(br_, bi_, dzr, -dzi)
                    across *= across
                    if across < r2 * d2 and along * (d2 - along) > 0:
                        blocked = True
                        break
                if not blocked:
                    for n in range(NW):
                        if side[i, n] * side[j, n] < 0:
                            ar, ai = rar[i, n], rai[i, n]
                            ca = cmul_im(dzr, -dzi, ar, ai)
                            ca *= cmul_im(dzr, -dzi, ar + wall_ab[n, w].real, ai + wall_ab[n, w].imag)
                            if ca < 0:
                                blocked = True
                                break
                if blocked:
                    continue
                best_d[k] = dist
                best_j[k] = j
        for k in range(8):
            j = best_j[k]
            if j >= 0:
                kind[w, i, k] = 2
                sender[w, i, k] = j
                sender_id[w, i, k] = robot_id[j, w]
                if own_atan:  # the bearing j -> i, as numpy takes it: z_i - z_j
                    back = math.atan2(z[i, w].imag - z[j, w].imag, z[i, w].real - z[j, w].real)
                else:
                    back = bearing[j, i, w]
                code[w, i, k] = (_sector(back - heading[j, w]) - motion_dir[j, w]) % 8
                speed_out[w, i, k] = speed[j, w]
                distance[w, i, k] = best_d[k]
            else:
                kind[w, i, k] = 0
                sender[w, i, k] = -1
                sender_id[w, i, k] = 0
                code[w, i, k] = 0
                speed_out[w, i, k] = 0
                distance[w, i, k] = _INF
        # reflections: walls only for a robot near some wall line (broad phase), discs always.
        # Only objects that can be within range are evaluated: a wall whose line, a disc whose
        # nearest point is beyond obstacle_range (with a margin far above rounding) gives a
        # distance beyond it on every channel, which never reflects and never wins the minimum
        # of a reflecting channel
        if not (act[i, w] and transmitting[i, w]):
            continue
        near = False
        for n in range(NW):
            line2 = side[i, n] * side[i, n]
            line2 *= wall_inv_l2[n, w]
            line2 += wall_add[n, w]
            wall_cand[n] = line2 <= range2 * (1.0 + 1e-9) + 1e-12
            if line2 <= range2:
                near = True
        n_cand = 0
        for n in range(NW):
            wall_cand[n] = wall_cand[n] and near
            if wall_cand[n]:
                # nor a wall whose segment is beyond range: no point of it inside a wedge is nearer
                ar, ai = rar[i, n], rai[i, n]
                abr, abi = wall_ab[n, w].real, wall_ab[n, w].imag
                t = _npmin(_npmax(cmul_re(ar, ai, abr, -abi) * -wall_inv_l2[n, w], 0.0), 1.0)
                if cabs(t * abr + ar, t * abi + ai) > obstacle_range * (1.0 + 1e-9) + 1e-12:
                    wall_cand[n] = False
            n_cand += wall_cand[n]
        for o in range(NO):
            cr = obst_z[o, w].real - zir
            ci = obst_z[o, w].imag - zii
            o_dist[o] = cabs(cr, ci)
            disc_cand[o] = obst_mask[o, w] and o_dist[o] - obst_radius[o, w] <= obstacle_range * (1.0 + 1e-9) + 1e-12
            n_cand += disc_cand[o]
            if own_atan:  # only a candidate's sector is read
                o_sec[o] = _sector(math.atan2(ci, cr) - heading[i, w]) if disc_cand[o] else 0
            else:
                o_sec[o] = _sector(obst_bearing[i, o, w] - heading[i, w])
        if n_cand == 0:
            continue
        for k in range(8):
            if best_j[k] >= 0:
                continue
            rd = _INF
            e0r, e0i = edges[i, k, w].real, edges[i, k, w].imag
            e1r, e1i = edges[i, k + 1, w].real, edges[i, k + 1, w].imag
            for n in range(NW):
                if not wall_cand[n]:
                    continue
                ar, ai = rar[i, n], rai[i, n]
                abr, abi = wall_ab[n, w].real, wall_ab[n, w].imag
                bbr, bbi = ar + abr, ai + abi
                t_proj = cmul_re(ar, ai, abr, -abi) * -wall_inv_l2[n, w]
                lo_a = cmul_im(e0r, e0i, ar, ai)
                lo_b = cmul_im(e0r, e0i, bbr, bbi)
                up_a = cmul_im(e1r, e1i, ar, ai)
                up_b = cmul_im(e1r, e1i, bbr, bbi)
                t_lo = lo_a / (lo_a - lo_b)
                t_up = up_a / (up_a - up_b)
                lo = _npmax(t_lo if lo_a < 0 else 0.0, t_up if up_a > 0 else 0.0)
                hi = _npmin(t_lo if lo_b < 0 else 1.0, t_up if up_b > 0 else 1.0)
                lo = _npmax(lo, 0.0)
                hi = _npmin(hi, 1.0)
                if lo > hi:
                    d = _INF
                else:
                    t = _npmin(_npmax(t_proj, lo), hi)
                    d = cabs(ar + t * abr, ai + t * abi)
                d += wall_add[n, w]
                rd = _npmin(rd, d)
            if NO:
                do = _INF
                for o in range(NO):
                    if not disc_cand[o]:
                        continue
                    cr = obst_z[o, w].real - zir
                    ci = obst_z[o, w].imag - zii
                    rad = obst_radius[o, w]
                    dist = o_dist[o]
                    direct = dist - rad if o_sec[o] == k else _INF
                    along0 = cmul_re(e0r, e0i, cr, ci)
                    acr0 = cmul_im(e0r, e0i, cr, ci)
                    disc0 = rad * rad - acr0 * acr0
                    miss0 = along0 <= 0 or disc0 < 0
                    entry0 = _INF if miss0 else along0 - math.sqrt(_npmax(disc0, 0.0))
                    along1 = cmul_re(e1r, e1i, cr, ci)
                    acr1 = cmul_im(e1r, e1i, cr, ci)
                    disc1 = rad * rad - acr1 * acr1
                    miss1 = along1 <= 0 or disc1 < 0
                    entry1 = _INF if miss1 else along1 - math.sqrt(_npmax(disc1, 0.0))
                    d = _npmin(direct, _npmin(entry0, entry1))
                    if dist < rad:
                        d = 0.0
                    do = _npmin(do, d)
                rd = _npmin(rd, do)
            if rd <= obstacle_range:
                kind[w, i, k] = 1
                sender_id[w, i, k] = robot_id[i, w]
                distance[w, i, k] = rd


@njit(cache=True, parallel=True)
def sense(
    z,
    act,
    transmitting,
    bearing,
    heading,
    motion_dir,
    speed,
    robot_id,
    comm_range,
    obstacle_range,
    range2,
    rad2,
    obst_z,
    obst_radius,
    obst_mask,
    obst_bearing,
    wall_a,
    wall_ab,
    wall_inv_l2,
    wall_add,
    wall_mask,
    edges,
    own_atan,
    kind,
    sender,
    sender_id,
    code,
    speed_out,
    distance,
    n_threads,
):
    """Receptions and reflections of every channel of every robot (``NumpySensing.sense`` without loss).

    Inputs in the world's storage layout (world index last): ``z`` (R, W) positions,
    ``bearing`` (R, R, W) the world-frame ``arctan2`` of p_j - p_i (unread, and may be empty, with
    ``own_atan``: the kernel then takes them itself, see :func:`atan2_matches_numpy`), ``heading`` (R, W),
    ``rad2`` (R + NO, W) squared radii of the bodies that block a line of sight,
    ``obst_bearing`` (R, NO, W) that of each disc centre, ``edges`` (R, 9, W) conjugated
    edge rays, walls as start, vector, 1/length^2, 0/inf mask (NW, W).  Outputs
    (W, R, 8), written in full.  ``n_threads``: numba's thread count (the worlds are split in
    that many chunks, each with its scratch arrays; the results do not depend on it).
    """
    R, W = z.shape
    NO = obst_z.shape[0]
    NW = wall_a.shape[0]
    n_chunks = max(1, min(W, n_threads))
    for c in prange(n_chunks):  # one chunk per thread: its scratch arrays allocated once
        side = np.empty((R, NW))
        rar = np.empty((R, NW))
        rai = np.empty((R, NW))
        best_d = np.empty(8)
        best_j = np.empty(8, np.int64)
        wall_cand = np.empty(NW, np.bool_)
        disc_cand = np.empty(NO, np.bool_)
        o_dist = np.empty(NO)
        o_sec = np.empty(NO, np.int64)
        for w in range(c * W // n_chunks, (c + 1) * W // n_chunks):
            _sense_world(
                w,
                z,
                act,
                transmitting,
                bearing,
                heading,
                motion_dir,
                speed,
                robot_id,
                comm_range,
                obstacle_range,
                range2,
                rad2,
                obst_z,
                obst_radius,
                obst_mask,
                obst_bearing,
                wall_a,
                wall_ab,
                wall_inv_l2,
                wall_add,
                wall_mask,
                edges,
                own_atan,
                kind,
                sender,
                sender_id,
                code,
                speed_out,
                distance,
                side,
                rar,
                rai,
                best_d,
                best_j,
                wall_cand,
                disc_cand,
                o_dist,
                o_sec,
            )


# --- motion ----------------------------------------------------------------------


@njit(cache=True)
def behaviour_moves(b, active, reached, motion_dir, speed, heading, speed_mps, scale, disp, live):
    """The start of a cycle of :meth:`sim_bus.world.motion.NumpyMotion.step` (all (R, W)): ``live``
    robots take behaviour ``b`` (``motion_dir``, ``speed`` updated in place; arrived robots' speed
    0) and their move per substep ``disp``, numpy's ``exp(1j * angle) * (speed_mps[speed] * scale)
    * live`` (the products as numpy's complex loop makes them, the exponential as
    :func:`exp_matches_numpy` checked)."""
    R, W = b.shape
    for i in range(R):
        for w in range(W):
            lv = active[i, w] and not reached[i, w]
            live[i, w] = lv
            if lv:
                motion_dir[i, w] = (motion_dir[i, w] + b[i, w] // 4) % 8
                speed[i, w] = b[i, w] % 4
            if reached[i, w]:
                speed[i, w] = 0
            a = heading[i, w] + motion_dir[i, w] * _SECTOR
            # 1j * a as numpy's complex product: (fma(0, a, -0), fma(0, 0, a))
            er, ei = _cexpi(_fma(0.0, a, -0.0), _fma(0.0, 0.0, a))
            f = speed_mps[speed[i, w]] * scale
            dr, di = cmul_re(er, ei, f, 0.0), cmul_im(er, ei, f, 0.0)
            m = 1.0 if lv else 0.0
            disp[i, w] = complex(cmul_re(dr, di, m, 0.0), cmul_im(dr, di, m, 0.0))


@njit(cache=True, inline="always")
def _cexpi(re, im):
    """``exp(re + i im)`` for ``re`` = +-0: (cos im, sin im), as the C library's ``cexp`` gives it."""
    e = math.exp(re)
    return e * math.cos(im), e * math.sin(im)


@njit(cache=True)
def _exps(x, out):
    for k in range(x.shape[0]):
        er, ei = _cexpi(_fma(0.0, x[k], -0.0), _fma(0.0, 0.0, x[k]))
        out[k] = complex(er, ei)


@functools.cache
def exp_matches_numpy(n: int = 1 << 16, seed: int = 0) -> bool:
    """Does :func:`behaviour_moves`' exponential give numpy's ``exp(1j * x)`` bit for bit here?

    Where numpy's complex ``exp`` is the C library's ``cexp`` (its cosine and sine), yes, and the
    moves of a cycle are computed in one kernel; otherwise numpy computes them.  Checked on the
    angles the motion takes (headings plus multiples of 45 degrees) and random ones, signed zeros
    among them, once per process."""
    rng = np.random.default_rng(seed)
    x = np.concatenate(
        [
            rng.uniform(-math.pi, math.pi, n) + rng.integers(0, 8, n) * _SECTOR,
            rng.normal(size=n) * 10.0 ** rng.integers(-10, 3, n),
            np.arange(8) * _SECTOR,
            [0.0, -0.0, math.pi, -math.pi],
        ]
    )
    out = np.empty(x.size, np.complex128)
    _exps(x, out)
    return bool(np.array_equal(out.view(np.int64), np.exp(1j * x).view(np.int64)))


@njit(cache=True, inline="always")
def _clearance(zr, zi, s, NW, wall_a, wall_ab, wall_inv_l2, obst_z, obst_radius, add, i, w):
    """Distance from one centre to static object ``s`` (walls first, then discs) plus its 0/inf mask."""
    if add[i, s, w] != 0.0:  # inf (masked or robot inactive): a finite distance + inf
        return add[i, s, w]
    if s < NW:
        ar = wall_a[s, w].real - zr
        ai = wall_a[s, w].imag - zi
        abr, abi = wall_ab[s, w].real, wall_ab[s, w].imag
        t = cmul_re(ar, ai, abr, -abi) * -wall_inv_l2[s, w]
        t = _npmin(_npmax(t, 0.0), 1.0)
        return cabs(t * abr + ar, t * abi + ai) + add[i, s, w]
    o = s - NW
    c = cabs(obst_z[o, w].real - zr, obst_z[o, w].imag - zi)
    c -= obst_radius[o, w]
    return c + add[i, s, w]


@njit(cache=True, inline="always")
def _robot_clearances(zs, i, still, S, NW, NO, wall_a, wall_ab, wall_inv_l2, obst_z, obst_radius, add, w, radius, c):
    """Clearances of robot ``i`` at every point of its trajectory into ``c`` (S+1, R, NS).

    At the later points only the objects that can matter are measured, the others are inf: a
    clearance changes by at most the distance travelled, so an object farther at the start than
    the nearest one by more than twice that, and than the robot's radius by more than that, can
    neither be the nearest nor be touched on the way (with a margin far above rounding)."""
    NS = NW + NO
    for s in range(NS):
        c[0, i, s] = _clearance(
            zs[0, i].real, zs[0, i].imag, s, NW, wall_a, wall_ab, wall_inv_l2, obst_z, obst_radius, add, i, w
        )
    if still:
        for n in range(1, S + 1):
            for s in range(NS):
                c[n, i, s] = c[0, i, s]
        return
    near = c[0, i, 0]
    for s in range(1, NS):
        near = _npmin(near, c[0, i, s])
    travel = 0.0
    for n in range(1, S + 1):
        travel = max(travel, cabs(zs[n, i].real - zs[0, i].real, zs[n, i].imag - zs[0, i].imag))
    travel = travel * (1.0 + 1e-9)
    reach = max(near + 2.0 * travel, radius + travel) + 1e-9
    for s in range(NS):
        measure = not c[0, i, s] > reach
        for n in range(1, S + 1):
            if measure:
                c[n, i, s] = _clearance(
                    zs[n, i].real, zs[n, i].imag, s, NW, wall_a, wall_ab, wall_inv_l2, obst_z, obst_radius, add, i, w
                )
            else:
                c[n, i, s] = _INF


@njit(cache=True, inline="always")
def _trajectory(z0, disp, cap, w, S, zs):
    """The capped free trajectory ``p0 + min(n, cap) * disp`` of every robot of world ``w``."""
    R = zs.shape[1]
    for i in range(R):
        dr, di = disp[i, w].real, disp[i, w].imag
        for n in range(S + 1):
            m = float(n) if n <= cap[i] else float(cap[i])
            zs[n, i] = complex(m * dr + z0[i, w].real, m * di + z0[i, w].imag)


@njit(cache=True, parallel=True)
def integrate(
    z0,
    disp,
    live,
    goal,
    S,
    tol,
    radius,
    release,
    fast_path,
    wall_a,
    wall_ab,
    wall_inv_l2,
    obst_z,
    obst_radius,
    static_add,
    pair_add,
    contact_pair,
    contact_static,
    new_p,
    new_s,
    reached_now,
    in_contact,
    collided,
    gap,
    clearance,
    n_threads,
):
    """One cycle of motion (``NumpyMotion._integrate`` with one displacement per substep).

    Updates ``z0`` (R, W), ``contact_pair`` (R, R, W) and ``contact_static`` (R, W) in
    place and writes the results in the (W, ...) outputs.  ``static_add`` (R, NS, W):
    0 / inf per robot and static object (None-equivalent: NS = 0 means no statics).
    """
    R, W = z0.shape
    NW = wall_a.shape[0]
    NO = obst_z.shape[0]
    NS = NW + NO
    n_chunks = max(1, min(W, n_threads))
    for chunk in prange(n_chunks):  # one chunk per thread: its scratch arrays allocated once
        zs = np.empty((S + 1, R), np.complex128)
        cap = np.empty(R, np.int64)
        arrives = np.empty(R, np.bool_)
        acap = np.empty(R, np.int64)
        still = np.empty(R, np.bool_)
        cm = np.empty((S + 1, R))
        sblock = np.empty(R, np.bool_)
        first = np.empty(R, np.int64)
        c = np.empty((S + 1, R, NS))
        d = np.empty((S + 1, R, R))
        dmin = np.empty((R, R))
        att_p = np.empty((R, R), np.bool_)
        for w in range(chunk * W // n_chunks, (chunk + 1) * W // n_chunks):
            _integrate_world(
                w,
                z0,
                disp,
                live,
                goal,
                S,
                tol,
                radius,
                release,
                fast_path,
                wall_a,
                wall_ab,
                wall_inv_l2,
                obst_z,
                obst_radius,
                static_add,
                pair_add,
                contact_pair,
                contact_static,
                new_p,
                new_s,
                reached_now,
                in_contact,
                collided,
                gap,
                clearance,
                zs,
                cap,
                arrives,
                acap,
                still,
                cm,
                sblock,
                first,
                c,
                d,
                dmin,
                att_p,
            )


@njit(cache=True)
def _integrate_world(
    w,
    z0,
    disp,
    live,
    goal,
    S,
    tol,
    radius,
    release,
    fast_path,
    wall_a,
    wall_ab,
    wall_inv_l2,
    obst_z,
    obst_radius,
    static_add,
    pair_add,
    contact_pair,
    contact_static,
    new_p,
    new_s,
    reached_now,
    in_contact,
    collided,
    gap,
    clearance,
    zs,
    cap,
    arrives,
    acap,
    still,
    cm,
    sblock,
    first,
    c,
    d,
    dmin,
    att_p,
):
    """World ``w`` of :func:`integrate`, with scratch arrays of the caller (set before use)."""
    R = z0.shape[0]
    NW = wall_a.shape[0]
    NO = obst_z.shape[0]
    NS = NW + NO
    two_r = 2.0 * radius
    cap[:] = S
    arrives[:] = False
    any_arrival = False
    _trajectory(z0, disp, cap, w, S, zs)
    for i in range(R):
        if not live[i, w]:
            continue
        gr, gi = goal[i, w].real, goal[i, w].imag
        last = 0 if disp[i, w].real == 0 and disp[i, w].imag == 0 else S  # one point: test it once
        for n in range(last + 1):
            if (
                not _beyond(zs[n, i].real - gr, zs[n, i].imag - gi, tol)
                and cabs(zs[n, i].real - gr, zs[n, i].imag - gi) <= tol
            ):
                arrives[i] = True
                any_arrival = True
                cap[i] = n
                break
    acap[:] = cap
    if any_arrival:  # uncapped, min(n, S) * disp is the trajectory already computed
        _trajectory(z0, disp, cap, w, S, zs)
    # a robot whose trajectory is one point (no move, or arrived where it stands): whatever
    # is computed from its place is the same at every substep, computed once
    for i in range(R):
        still[i] = cap[i] == 0 or (disp[i, w].real == 0 and disp[i, w].imag == 0)
    sblock[:] = False
    first[:] = S
    if NS:
        for i in range(R):
            _robot_clearances(
                zs, i, still[i], S, NW, NO, wall_a, wall_ab, wall_inv_l2, obst_z, obst_radius, static_add, w, radius, c
            )
        blocked_any = False
        for i in range(R):
            for n in range(S):
                hit = False
                for s in range(NS):
                    if c[n + 1, i, s] < _npmin(c[n, i, s], radius):
                        hit = True
                        break
                if hit:
                    first[i] = n
                    blocked_any = True
                    break
        if blocked_any:
            for i in range(R):
                sblock[i] = first[i] < acap[i]
                cap[i] = min(acap[i], first[i])
            _trajectory(z0, disp, cap, w, S, zs)
            for i in range(R):
                if cap[i] != acap[i]:  # only a shortened trajectory moved
                    still[i] = still[i] or cap[i] == 0
                    _robot_clearances(
                        zs,
                        i,
                        still[i],
                        S,
                        NW,
                        NO,
                        wall_a,
                        wall_ab,
                        wall_inv_l2,
                        obst_z,
                        obst_radius,
                        static_add,
                        w,
                        radius,
                        c,
                    )
        for n in range(S + 1):
            for i in range(R):
                m = c[n, i, 0]
                for s in range(1, NS):
                    m = _npmin(m, c[n, i, s])
                cm[n, i] = m
    # robot pairs along the capped trajectories: unless some pair can come within 2r (a few
    # cycles in a thousand), only each pair's nearest point is measured exactly
    s0 = -1
    may_touch = not fast_path or not _pairs_apart(zs, still, pair_add, w, S, two_r, dmin)
    if may_touch:
        s0 = _pair_distances(zs, still, pair_add, w, S, two_r, d, dmin)
    att_p[:] = False
    if fast_path and s0 < 0:
        # free motion is the answer; without a touch d holds no distances and d_end is taken below
        # where a contact needs it
        att_s = sblock  # read only from here on, as are cap and d
        cnt = cap
        d_end = d[S]
    else:
        # substep by substep, a robot stopped by a static object counts only once it got there
        att_s = np.zeros(R, np.bool_)
        if s0 < 0:
            s0 = 0
        cnt, d_end = _resolve(zs, d, s0, cap, live, disp, w, pair_add, sblock, first, S, two_r, att_p, att_s, dmin)
    # positions and contacts
    for i in range(R):
        z0[i, w] = zs[cnt[i], i]
    for i in range(R):
        for j in range(R):
            t = att_p[i, j] or dmin[i, j] < two_r
            new_p[w, i, j] = t and not contact_pair[i, j, w]
            t = t or contact_pair[i, j, w]
            if t and not may_touch:
                d_end[i, j] = cabs(zs[S, j].real - zs[S, i].real, zs[S, j].imag - zs[S, i].imag) + pair_add[i, j, w]
            contact_pair[i, j, w] = t and d_end[i, j] < two_r + release
    g = dmin[0, 0]
    for i in range(R):
        for j in range(R):
            g = _npmin(g, dmin[i, j])
    gap[w] = g - two_r
    if NS:
        cl = _INF
        first_cl = True
        for i in range(R):
            v = cm[0, i]
            for n in range(1, cnt[i] + 1):
                v = _npmin(v, cm[n, i])
            ts = v < radius or att_s[i]
            new_s[w, i] = ts and not contact_static[i, w]
            ts = ts or contact_static[i, w]
            contact_static[i, w] = ts and cm[cnt[i], i] < radius + release
            cl = v if first_cl else _npmin(cl, v)
            first_cl = False
        clearance[w] = cl - radius
    else:
        for i in range(R):
            new_s[w, i] = False
            contact_static[i, w] = False
        clearance[w] = _INF
    for i in range(R):
        reached_now[w, i] = arrives[i] and cnt[i] >= acap[i]
        hit = new_s[w, i]
        touch = contact_static[i, w]
        for j in range(R):
            hit = hit or new_p[w, i, j]
            touch = touch or contact_pair[i, j, w]
        collided[w, i] = hit
        in_contact[w, i] = touch


@njit(cache=True, inline="always")
def _pairs_apart(zs, still, pair_add, w, S, two_r, dmin):
    """Does every robot pair of world ``w`` stay surely farther apart than 2r along the trajectories?
    If so, each pair's least distance over the points, into ``dmin`` (R, R), exactly as every
    distance would give it: the squared distances (no division, no root) tell which points can be
    the nearest, with a margin far above rounding, and only those are measured.  False (``dmin``
    partly written): some pair can touch, and every distance is needed."""
    R = zs.shape[1]
    for i in range(R):
        dmin[i, i] = cabs(0.0, 0.0) + pair_add[i, i, w]
        for j in range(i + 1, R):
            if pair_add[i, j, w] != 0.0:  # inf (symmetric): a pair that does not count
                dmin[i, j] = dmin[j, i] = pair_add[i, j, w]
                continue
            last = 0 if still[i] and still[j] else S  # one point: the same distance throughout
            qmin = _INF
            for n in range(last + 1):
                dx = zs[n, j].real - zs[n, i].real
                dy = zs[n, j].imag - zs[n, i].imag
                if not _beyond(dx, dy, two_r):
                    return False
                q = dx * dx + dy * dy
                qmin = q if q < qmin else qmin
            # a point whose squared distance exceeds the least by more than rounding is farther
            lim = qmin * (1.0 + 1e-12) + 1e-300
            m = _INF
            for n in range(last + 1):
                dx = zs[n, j].real - zs[n, i].real
                dy = zs[n, j].imag - zs[n, i].imag
                if dx * dx + dy * dy <= lim:
                    m = _npmin(m, cabs(dx, dy) + pair_add[i, j, w])
            dmin[i, j] = dmin[j, i] = m
    return True


@njit(cache=True, inline="always")
def _min_over_points(d, last, dmin):
    """``dmin[i, j]``: the least of ``d[0..last, i, j]`` (numpy's ``minimum`` in order)."""
    R = d.shape[1]
    for i in range(R):
        for j in range(R):
            m = d[0, i, j]
            for n in range(1, last + 1):
                m = _npmin(m, d[n, i, j])
            dmin[i, j] = m


@njit(cache=True, inline="always")
def _pair_distances(zs, still, pair_add, w, S, two_r, d, dmin):
    """Every pair distance of world ``w`` at every trajectory point into ``d`` (S+1, R, R) and their
    minimum over the points into ``dmin``; returns the first substep s at which some distance falls
    below both 2r and its value at s (-1: none)."""
    R = zs.shape[1]
    for i in range(R):
        for n in range(S + 1):
            d[n, i, i] = cabs(0.0, 0.0) + pair_add[i, i, w]
        for j in range(i + 1, R):
            if pair_add[i, j, w] != 0.0:  # inf (symmetric): a pair that does not count
                for n in range(S + 1):
                    d[n, i, j] = d[n, j, i] = pair_add[i, j, w]
                continue
            for n in range(S + 1):
                if n > 0 and still[i] and still[j]:
                    d[n, i, j] = d[0, i, j]
                    d[n, j, i] = d[0, j, i]
                    continue
                # |z_j - z_i| = |z_i - z_j| bit for bit (negation is exact): computed once
                dd = cabs(zs[n, j].real - zs[n, i].real, zs[n, j].imag - zs[n, i].imag)
                d[n, i, j] = dd + pair_add[i, j, w]
                d[n, j, i] = dd + pair_add[j, i, w]
    s0 = -1
    for s in range(S):
        for i in range(R):
            for j in range(R):
                if d[s + 1, i, j] < _npmin(d[s, i, j], two_r):
                    s0 = s
                    break
            if s0 >= 0:
                break
        if s0 >= 0:
            break
    _min_over_points(d, S, dmin)
    return s0


@njit(cache=True)
def _resolve(zs, d_all, s0, cap, live, disp, w, pair_add, sblock, first, S, two_r, att_p, att_s, dmin):
    """Robot-robot blocking substep by substep for one world (``NumpyMotion._resolve``).

    Updates ``att_p``, ``att_s`` and ``dmin`` in place; returns the moves made and the
    pair distances at the end.
    """
    R = cap.shape[0]
    cnt = np.empty(R, np.int64)
    mover = np.empty(R, np.bool_)
    for i in range(R):
        cnt[i] = min(cap[i], s0)
        mover[i] = live[i, w] and (disp[i, w].real != 0 or disp[i, w].imag != 0)
        if sblock[i] and first[i] < s0:
            att_s[i] = True
    d_prev = d_all[s0].copy()
    _min_over_points(d_all, s0, dmin)
    moving = np.empty(R, np.bool_)
    tc = np.empty(R, np.int64)
    thr = np.empty((R, R))
    d = np.empty((R, R))
    hit_p = np.empty((R, R), np.bool_)
    blame = np.empty((R, R), np.bool_)
    hit = np.empty(R, np.bool_)
    for _ in range(s0, S):
        for i in range(R):
            if sblock[i] and cnt[i] == first[i]:
                att_s[i] = True
            moving[i] = mover[i] and cnt[i] < cap[i]
        for i in range(R):
            for j in range(R):
                thr[i, j] = _npmin(d_prev[i, j], two_r)
        while True:
            for i in range(R):
                tc[i] = cnt[i] + (1 if moving[i] else 0)
            any_hit = False
            for i in range(R):
                d[i, i] = cabs(0.0, 0.0) + pair_add[i, i, w]
                hit_p[i, i] = d[i, i] < thr[i, i]
                any_hit = any_hit or hit_p[i, i]
                for j in range(i + 1, R):
                    if pair_add[i, j, w] != 0.0:
                        d[i, j] = d[j, i] = pair_add[i, j, w]
                        hit_p[i, j] = hit_p[j, i] = False  # inf < thr never holds
                        continue
                    dd = cabs(zs[tc[j], j].real - zs[tc[i], i].real, zs[tc[j], j].imag - zs[tc[i], i].imag)
                    d[i, j] = dd + pair_add[i, j, w]
                    d[j, i] = dd + pair_add[j, i, w]
                    hit_p[i, j] = d[i, j] < thr[i, j]
                    hit_p[j, i] = d[j, i] < thr[j, i]
                    any_hit = any_hit or hit_p[i, j] or hit_p[j, i]
            if not any_hit:
                break
            for i in range(R):
                zc = zs[cnt[i], i]
                for j in range(R):
                    if not hit_p[i, j]:
                        blame[i, j] = False
                        continue
                    stay = cabs(zs[tc[j], j].real - zc.real, zs[tc[j], j].imag - zc.imag) + pair_add[i, j, w]
                    blame[i, j] = d[i, j] < stay
            any_blocked = False
            for i in range(R):
                h = False
                for j in range(R):
                    if blame[i, j] or (hit_p[i, j] and not (blame[i, j] or blame[j, i])):
                        h = True
                        break
                hit[i] = h and moving[i]
                any_blocked = any_blocked or hit[i]
            if not any_blocked:
                break
            for i in range(R):
                for j in range(R):
                    att_p[i, j] = att_p[i, j] or hit_p[i, j]
                moving[i] = moving[i] and not hit[i]
        any_moving = False
        for i in range(R):
            any_moving = any_moving or moving[i]
        if not any_moving:
            for i in range(R):
                if sblock[i] and cnt[i] == first[i]:
                    att_s[i] = True
            break
        for i in range(R):
            cnt[i] = tc[i]
        for i in range(R):
            for j in range(R):
                d_prev[i, j] = d[i, j]
                dmin[i, j] = _npmin(dmin[i, j], d[i, j])
    return cnt, d_prev


# --- evaluation terms ------------------------------------------------------------


@njit(cache=True)
def _distances_world(
    w,
    z,
    goal,
    act,
    pair_valid,
    comm_range,
    obstacle_range,
    wall_a,
    wall_ab,
    wall_inv_l2,
    wall_mask,
    obst_z,
    obst_radius,
    obst_mask,
    d_w,
    d_r,
    d_g,
):
    """World ``w`` of :func:`distances`."""
    R = z.shape[0]
    NW = wall_a.shape[0]
    NO = obst_z.shape[0]
    for i in range(R):
        zr, zi = z[i, w].real, z[i, w].imag
        a = act[i, w]
        sr = 0.0
        for j in range(R):
            if pair_valid[i, j, w] == 0.0:
                v = 0.0  # a finite distance times 0
            elif _beyond(z[j, w].real - zr, z[j, w].imag - zi, comm_range):
                v = comm_range * pair_valid[i, j, w]
            else:
                v = _npmin(cabs(z[j, w].real - zr, z[j, w].imag - zi), comm_range) * pair_valid[i, j, w]
            sr = v if j == 0 else sr + v
        sw = 0.0
        for n in range(NW):
            if not wall_mask[n, w]:
                v = 0.0
            else:
                ar = wall_a[n, w].real - zr
                ai = wall_a[n, w].imag - zi
                abr, abi = wall_ab[n, w].real, wall_ab[n, w].imag
                t = cmul_re(ar, ai, abr, -abi) * -wall_inv_l2[n, w]
                t = _npmin(_npmax(t, 0.0), 1.0)
                if _beyond(t * abr + ar, t * abi + ai, obstacle_range):
                    v = obstacle_range
                else:
                    v = _npmin(cabs(t * abr + ar, t * abi + ai), obstacle_range)
            sw = v if n == 0 else sw + v
        so = 0.0
        for o in range(NO):
            if not obst_mask[o, w]:
                v = 0.0
            else:
                v = cabs(obst_z[o, w].real - zr, obst_z[o, w].imag - zi) - obst_radius[o, w]
                v = _npmin(_npmax(v, 0.0), obstacle_range)
            so = v if o == 0 else so + v
        dw = 0.0
        if NW:
            dw += sw
        if NO:
            dw += so
        f = 1.0 if a else 0.0
        d_w[w, i] = dw * f
        d_r[w, i] = sr * f
        d_g[w, i] = cabs(goal[i, w].real - zr, goal[i, w].imag - zi) * f


@njit(cache=True, parallel=True)
def distances(
    z,
    goal,
    act,
    pair_valid,
    comm_range,
    obstacle_range,
    wall_a,
    wall_ab,
    wall_inv_l2,
    wall_mask,
    obst_z,
    obst_radius,
    obst_mask,
    d_w,
    d_r,
    d_g,
):
    """The evaluation terms d_w, d_r, d_g of every robot (``NumpyEvaluation.distances``), written (W, R)."""
    W = z.shape[1]
    for w in prange(W):
        _distances_world(
            w,
            z,
            goal,
            act,
            pair_valid,
            comm_range,
            obstacle_range,
            wall_a,
            wall_ab,
            wall_inv_l2,
            wall_mask,
            obst_z,
            obst_radius,
            obst_mask,
            d_w,
            d_r,
            d_g,
        )


@njit(cache=True)
def _distance_sum_world(w, p_self, p_other, active, comm_range, out, v):
    """World ``w`` of :func:`robot_distance_sum`; ``v`` (R,) scratch."""
    R = active.shape[1]
    for i in range(R):
        for j in range(R):
            dx = p_self[w, i, 0] - p_other[w, j, 0]
            dy = p_self[w, i, 1] - p_other[w, j, 1]
            dd = _npmin(math.sqrt(dx * dx + dy * dy), comm_range)
            v[j] = dd if (active[w, j] and active[w, i] and i != j) else 0.0
        out[w, i] = _pairwise8(v, R)


@njit(cache=True, parallel=True)
def robot_distance_sum(p_self, p_other, active, comm_range, out):
    """(W, R): sum over the other active robots j of min(|p_self_i - p_other_j|, comm_range),
    as :func:`locirl_hw.learning.train.robot_distance_sum` computes it in numpy."""
    W, R = active.shape
    for w in prange(W):
        v = np.empty(R)
        _distance_sum_world(w, p_self, p_other, active, comm_range, out, v)


@njit(cache=True, parallel=True)
def sense_and_distances(
    z,
    act,
    transmitting,
    bearing,
    heading,
    motion_dir,
    speed,
    robot_id,
    comm_range,
    obstacle_range,
    range2,
    rad2,
    obst_z,
    obst_radius,
    obst_mask,
    obst_bearing,
    wall_a,
    wall_ab,
    wall_inv_l2,
    wall_add,
    wall_mask,
    edges,
    own_atan,
    kind,
    sender,
    sender_id,
    code,
    speed_out,
    distance,
    goal,
    pair_valid,
    d_w,
    d_r,
    d_g,
    p_then,
    pos,
    active,
    d_r_then,
    n_threads,
):
    """:func:`sense`, :func:`distances` and, if ``p_then`` has worlds, :func:`robot_distance_sum`
    (``p_then``, ``pos``, ``active`` in the public (W, R, ...) layout) in one parallel loop: the
    trainer needs all three of one state, and each launch of a parallel loop costs its threads'
    wake-up."""
    R, W = z.shape
    NO = obst_z.shape[0]
    NW = wall_a.shape[0]
    then = p_then.shape[0] > 0
    n_chunks = max(1, min(W, n_threads))
    for c in prange(n_chunks):  # one chunk per thread: its scratch arrays allocated once
        side = np.empty((R, NW))
        rar = np.empty((R, NW))
        rai = np.empty((R, NW))
        best_d = np.empty(8)
        best_j = np.empty(8, np.int64)
        wall_cand = np.empty(NW, np.bool_)
        disc_cand = np.empty(NO, np.bool_)
        o_dist = np.empty(NO)
        o_sec = np.empty(NO, np.int64)
        v = np.empty(R)
        for w in range(c * W // n_chunks, (c + 1) * W // n_chunks):
            _sense_world(
                w,
                z,
                act,
                transmitting,
                bearing,
                heading,
                motion_dir,
                speed,
                robot_id,
                comm_range,
                obstacle_range,
                range2,
                rad2,
                obst_z,
                obst_radius,
                obst_mask,
                obst_bearing,
                wall_a,
                wall_ab,
                wall_inv_l2,
                wall_add,
                wall_mask,
                edges,
                own_atan,
                kind,
                sender,
                sender_id,
                code,
                speed_out,
                distance,
                side,
                rar,
                rai,
                best_d,
                best_j,
                wall_cand,
                disc_cand,
                o_dist,
                o_sec,
            )
            _distances_world(
                w,
                z,
                goal,
                act,
                pair_valid,
                comm_range,
                obstacle_range,
                wall_a,
                wall_ab,
                wall_inv_l2,
                wall_mask,
                obst_z,
                obst_radius,
                obst_mask,
                d_w,
                d_r,
                d_g,
            )
            if then:
                _distance_sum_world(w, p_then, pos, active, comm_range, d_r_then, v)


# --- the assumptions, checked on this machine ---------------------------------------


@njit(cache=True)
def _products(a, b, out):
    for k in range(a.shape[0]):
        out[k] = complex(
            cmul_re(a[k].real, a[k].imag, b[k].real, b[k].imag), cmul_im(a[k].real, a[k].imag, b[k].real, b[k].imag)
        )


@njit(cache=True)
def _abs(a, out):
    for k in range(a.shape[0]):
        out[k] = cabs(a[k].real, a[k].imag)


@njit(cache=True)
def _sums(v, n, out):
    for k in range(v.shape[0]):
        out[k] = _pairwise8(v[k], n)


@njit(cache=True)
def _atan2s(y, x, out):
    for k in range(y.shape[0]):
        out[k] = math.atan2(y[k], x[k])


@functools.cache
def atan2_matches_numpy(n: int = 1 << 16, seed: int = 0) -> bool:
    """Does a compiled ``math.atan2`` give numpy's ``arctan2`` bit for bit on this machine?

    Where numpy's loop calls the C library's ``atan2`` (as numba's does), yes, and the sensing
    kernels take the bearings themselves, only those of the pairs in range and the discs near
    enough (``own_atan``); where numpy has a SIMD loop of its own (AVX-512), no, and numpy computes
    every bearing for them, as the module doc says.  Checked on random values over many scales,
    with signed zeros, infinities and NaN among them, once per process."""
    rng = np.random.default_rng(seed)
    scale = 10.0 ** rng.integers(-12, 12, (2, n))
    y, x = rng.normal(size=(2, n)) * scale
    special = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 5e-324, 1e308])
    y = np.concatenate([y, np.repeat(special, special.size)])
    x = np.concatenate([x, np.tile(special, special.size)])
    out = np.empty(y.size)
    _atan2s(y, x, out)
    return bool(np.array_equal(out.view(np.int64), np.arctan2(y, x).view(np.int64)))


def matches_numpy(n: int = 4096, seed: int = 0) -> bool:
    """Do these kernels compute complex products, ``abs`` and sums as this machine's numpy does?

    numpy picks its loops by CPU: with FMA3/AVX2 its complex product uses a fused
    multiply-add, as :func:`cmul_re` does; without, it does not, and the kernels would
    differ from the numpy world (so would the streams).  Checked on random values, with
    an array and a broadcast scalar as the second operand, and a sum of 8 and of 9.
    """
    rng = np.random.default_rng(seed)
    a = (rng.normal(size=n) + 1j * rng.normal(size=n)) * rng.choice([1e-3, 1.0, 10.0], n)
    b = rng.normal(size=n) + 1j * rng.normal(size=n)
    out = np.empty(n, np.complex128)
    _products(a, b, out)
    ok = np.array_equal(out, a * b)
    _products(a, np.full(n, b[0]), out)
    ok &= np.array_equal(out, a * b[0])
    absolute = np.empty(n)
    _abs(a, absolute)
    ok &= np.array_equal(absolute, np.abs(a))
    for m in (8, 9):
        v = rng.random((n, m)) * rng.choice([1e-8, 1.0, 1e8], (n, m))
        sums = np.empty(n)
        _sums(v, m, sums)
        ok &= np.array_equal(sums, v.sum(axis=1))
    return bool(ok)


# --- the world state's derived arrays ------------------------------------------------


@njit(cache=True)
def derive_columns(
    cols,
    act,
    wall_mask,
    walls_z,
    obstacle_mask,
    obstacle_radius,
    robot_rad2,
    pair_add,
    pair_valid,
    act_f,
    wall_a,
    wall_ab,
    wall_inv_l2,
    wall_add,
    static_add,
    rad2,
):
    """``WorldState._derive`` of the worlds ``cols`` into the derived arrays (world index last), as
    numpy computes them: ``pair_add``/``pair_valid`` (R, R, W), ``act_f`` (R, W), the walls'
    start, vector, ``geometry.inverse_square_length`` and 0/inf mask (NW, W, empty without walls),
    ``static_add`` (R, NW + NO, W, empty without walls and discs) and ``rad2`` (R + NO, W);
    ``robot_rad2``: the robot radius squared."""
    R = act.shape[0]
    NW = wall_mask.shape[0]
    NO = obstacle_mask.shape[0]
    NS = static_add.shape[1]
    for w in cols:
        for i in range(R):
            for j in range(R):
                ok = act[i, w] and act[j, w] and i != j
                pair_add[i, j, w] = 0.0 if ok else _INF
                pair_valid[i, j, w] = 1.0 if ok else 0.0
            act_f[i, w] = 1.0 if act[i, w] else 0.0
            rad2[i, w] = robot_rad2 if act[i, w] else 0.0
            for s in range(NS):
                m = wall_mask[s, w] if s < NW else obstacle_mask[s - NW, w]
                static_add[i, s, w] = 0.0 if act[i, w] and m else _INF
        for n in range(wall_a.shape[0]):
            a = walls_z[n, 0, w]
            ab = complex(walls_z[n, 1, w].real - a.real, walls_z[n, 1, w].imag - a.imag)
            wall_a[n, w] = a
            wall_ab[n, w] = ab
            l2 = cabs(ab.real, ab.imag)
            l2 *= l2
            wall_inv_l2[n, w] = 1.0 / _npmax(l2, 1e-300)
            wall_add[n, w] = 0.0 if wall_mask[n, w] else _INF
        for o in range(NO):
            r = obstacle_radius[o, w]
            rad2[R + o, w] = r * r if obstacle_mask[o, w] else 0.0
