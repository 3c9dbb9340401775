"""The compiled composition of :mod:`ccb.nullspace`: the recursion and SNS in one numba call.

Why it exists: ``Composer.step`` runs once per controller update of every simulated arm, and
at its sizes (n ~ 7 joints, tasks of m <= 6 rows) the numpy composition spends its time in
hundreds of tiny numpy and LAPACK calls; the same arithmetic as compiled loops is over an
order of magnitude faster (``ccb bench`` measures both; ``cache=True`` keeps the machine
code in ``__pycache__``, so only a cold cache compiles). :mod:`ccb.nullspace` checks the
input and documents the method; this module only computes.

Its small linear algebra, written out because LAPACK's call overhead dominates at these
sizes: a Householder QR with column pivoting (geqp3's method, with the column norms
recomputed rather than downdated) for row-space bases and ranks; for a task's damped command
a Cholesky solve of its Gram matrix when no singular value needs damping, else a cyclic
Jacobi eigen-decomposition of it (relative accuracy, Demmel-Veselić 1992). Everything is
sequential, so the same input gives bit-identical output. Units: steps and bounds in [rad]
(or [m] for prismatic joints), task steps in the task's units.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ccb.warmup import announce_compiles

announce_compiles()  # a cold cache compiles for a minute: say so (ccb.warmup)

RANK_RCOND = 1e-10
"""Singular values below RANK_RCOND * ‖J‖_F count as zero in ranks and projectors."""
COMMAND_RCOND = 1e-6
"""Singular values below COMMAND_RCOND * ‖J‖_F are not commanded (Gram rounding is ~1e-8)."""

_FEASIBLE = 1e-12  # [rad] slack when testing a step against its bounds
_TINY = 1e-12  # a command shorter than this counts as zero # [rad]
_EPS = 2.220446049250313e-16  # float64 machine epsilon
_SWEEPS = 40  # Jacobi sweeps at most; a Gram matrix of m <= 7 converges in ~5

# Results of a search for one scale level (see _saturate).
_NONE, _FOUND = 0, 1


# --- small linear algebra ----------------------------------------------------------------


@njit(cache=True)
def _eigh(G, U):
    """Eigen-decomposition of the symmetric ``G`` (m x m) by cyclic Jacobi, in place: the
    eigenvalues are left on G's diagonal, the eigenvectors in U's columns.

    A rotation is skipped once |g_pq| <= m ε √(g_pp g_qq), which gives a Gram matrix's
    eigenvalues to high relative accuracy.
    """
    m = G.shape[0]
    for i in range(m):
        for j in range(m):
            U[i, j] = 1.0 if i == j else 0.0
    for _ in range(_SWEEPS):
        rotated = False
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = G[p, q]
                app, aqq = G[p, p], G[q, q]
                # Squared (no square roots in the hot loop); an overflow takes the plain test.
                big = app * aqq
                if apq == 0.0 or (
                    apq * apq <= (m * _EPS) ** 2 * abs(big)
                    if big < math.inf and big > -math.inf
                    else abs(apq) <= m * _EPS * math.sqrt(abs(app)) * math.sqrt(abs(aqq))
                ):
                    continue
                rotated = True
                theta = (aqq - app) / (2.0 * apq)
                if abs(theta) > 1e150:  # θ² would overflow
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                G[p, p] = app - t * apq
                G[q, q] = aqq + t * apq
                G[p, q] = G[q, p] = 0.0
                for r in range(m):
                    if r != p and r != q:
                        grp, grq = G[r, p], G[r, q]
                        G[r, p] = G[p, r] = c * grp - s * grq
                        G[r, q] = G[q, r] = s * grp + c * grq
                for r in range(m):
                    urp, urq = U[r, p], U[r, q]
                    U[r, p] = c * urp - s * urq
                    U[r, q] = s * urp + c * urq
        if not rotated:
            break


@njit(cache=True)
def dls_factors(A, tol2, lam2, eps2, G, U, d):
    """Factors of the damped inverse ``A⁺ = Aᵀ U diag(1/d) Uᵀ``, from ``AAᵀ = U Σ² Uᵀ``.

    Writes U (m x m) and d (m); G (m x m) is scratch. ``d = σ² + λ(σ)²`` with
    λ(σ)² = λ_max² (1 - σ²/ε²) below ε (``lam2`` = λ_max², ``eps2`` = ε²; see
    :func:`ccb.nullspace.damped_pinv`), and ``d = inf`` (nothing commanded) where
    d <= ``tol2``. A well-conditioned A (every σ² above ε² and tol2) is not damped.
    """
    m = A.shape[0]
    _gram(A, G)
    _eigh(G, U)
    wmin = math.inf
    for i in range(m):
        wmin = min(wmin, G[i, i])
    damp = not (wmin > tol2 and (wmin >= eps2 or lam2 == 0.0)) and lam2 > 0.0 and eps2 > 0.0
    for i in range(m):
        w = G[i, i]
        if damp:
            w += lam2 * max(0.0, 1.0 - w / eps2)
        d[i] = w if w > tol2 else math.inf


@njit(cache=True)
def _gram(A, G):
    """``G = A Aᵀ`` (m x m)."""
    m, n = A.shape
    for i in range(m):
        for j in range(i, m):
            s = 0.0
            for col in range(n):
                s += A[i, col] * A[j, col]
            G[i, j] = G[j, i] = s


@njit(cache=True)
def _cholesky(G, shift, C, inv):
    """Lower Cholesky factor ``C`` of ``G - shift I`` and the reciprocals ``inv`` of its
    diagonal (multiplying by them keeps divisions out of the dependency chains); False if
    ``G - shift I`` is not positive definite, i.e. (to rounding) if G has an eigenvalue
    <= shift."""
    m = G.shape[0]
    for j in range(m):
        s = G[j, j] - shift
        for k in range(j):
            s -= C[j, k] * C[j, k]
        if not s > 0.0:
            return False
        C[j, j] = math.sqrt(s)
        inv[j] = 1.0 / C[j, j]
        for i in range(j + 1, m):
            t = G[i, j]
            for k in range(j):
                t -= C[i, k] * C[j, k]
            C[i, j] = t * inv[j]
    return True


@njit(cache=True)
def _command(A, tol2, lam2, eps2, x, dx, step, b, G, U, d, Y):
    """``step = A⁺ x`` and ``b = A⁺ dx`` for the damped inverse of :func:`dls_factors`.

    When no σ² needs damping or falls below tol2 (all σ² > max(ε², tol2), told by a Cholesky
    of AAᵀ - max(ε², tol2) I), A⁺ = Aᵀ(AAᵀ)⁻¹ is solved by Cholesky, a fraction of the cost
    of the eigen-decomposition; the result is the same to rounding. G, U (m x m), d (m) and
    Y (4 x m) are scratch.
    """
    m = A.shape[0]
    _gram(A, G)
    if _cholesky(G, max(eps2, tol2) if lam2 > 0.0 else tol2, U, d) and _cholesky(G, 0.0, U, d):
        for i in range(m):  # Y = (C Cᵀ)⁻¹ [x dx], the two independent chains interleaved
            s, t = x[i], dx[i]
            for k in range(i):
                s -= U[i, k] * Y[0, k]
                t -= U[i, k] * Y[1, k]
            Y[0, i], Y[1, i] = s * d[i], t * d[i]
        for i in range(m - 1, -1, -1):
            s, t = Y[0, i], Y[1, i]
            for k in range(i + 1, m):
                s -= U[k, i] * Y[0, k]
                t -= U[k, i] * Y[1, k]
            Y[0, i], Y[1, i] = s * d[i], t * d[i]
    else:
        dls_factors(A, tol2, lam2, eps2, G, U, d)
        for i in range(m):  # Y = diag(1/d) Uᵀ [x dx]
            s, t = 0.0, 0.0
            for r in range(m):
                s += x[r] * U[r, i]
                t += dx[r] * U[r, i]
            Y[0, i], Y[1, i] = s / d[i], t / d[i]
        for r in range(m):  # Y = U Y, through the last rows of Y as scratch
            s, t = 0.0, 0.0
            for i in range(m):
                s += U[r, i] * Y[0, i]
                t += U[r, i] * Y[1, i]
            Y[2, r], Y[3, r] = s, t
        Y[:2] = Y[2:]
    step[:] = 0.0  # [step b] = Aᵀ Y
    b[:] = 0.0
    for r in range(m):
        for col in range(A.shape[1]):
            step[col] += Y[0, r] * A[r, col]
            b[col] += Y[1, r] * A[r, col]


@njit(cache=True)
def _pivoted_qr(X, tol, tau):
    """Householder QR with column pivoting of ``X`` (n x m), in place and packed as LAPACK's
    geqp3 leaves it (R on and above the diagonal, reflectors below, their factors in tau).

    Returns the rank, the number of |R_ii| > ``tol``: pivoting puts the remaining column of
    largest norm next, so |R_ii| falls and the factorisation stops at the first one <= tol.
    """
    n, m = X.shape
    for i in range(min(n, m)):
        best, jb = -1.0, i
        for j in range(i, m):  # the first column of largest remaining norm, like geqp3
            s = 0.0
            for r in range(i, n):
                s += X[r, j] * X[r, j]
            if s > best:
                best, jb = s, j
        norm = math.sqrt(best)
        if norm <= tol:
            return i
        if jb != i:
            for r in range(n):
                X[r, i], X[r, jb] = X[r, jb], X[r, i]
        alpha = X[i, i]
        beta = -norm if alpha >= 0.0 else norm
        tau[i] = (beta - alpha) / beta
        scale = 1.0 / (alpha - beta)
        for r in range(i + 1, n):
            X[r, i] *= scale
        X[i, i] = beta
        for j in range(i + 1, m):  # H = I - τ v vᵀ, v = (1, X[i+1:, i])
            _reflect(X, i, tau[i], X, j)
    return min(n, m)


@njit(cache=True)
def _reflect(V, i, t, A, j):
    """Column j of A times the Householder reflector H = I - t v vᵀ, v = (1, V[i+1:, i]),
    on rows i and below, in place."""
    s = A[i, j]
    for r in range(i + 1, V.shape[0]):
        s += V[r, i] * A[r, j]
    s *= t
    A[i, j] -= s
    for r in range(i + 1, V.shape[0]):
        A[r, j] -= s * V[r, i]


@njit(cache=True)
def shrink(P, M, tol, X, tau, Q):
    """``P -= M⁺M`` for ``M = J P`` (m x n), in place: the nullspace of one more task.

    M⁺M = Q Qᵀ for an orthonormal basis Q of M's row space, from the pivoted QR of Mᵀ with
    rank tol ``tol``; no 1/σ, so it is bounded at singularities. X (n x m), tau (min(n, m))
    and Q (n x n) are scratch.
    """
    m, n = M.shape
    for i in range(m):
        for col in range(n):
            X[col, i] = M[i, col]
    r = _pivoted_qr(X, tol, tau)
    for i in range(n):  # Q = H_0 .. H_(r-1) [I_r; 0], applied backwards like LAPACK's orgqr
        for j in range(r):
            Q[i, j] = 1.0 if i == j else 0.0
    for i in range(r - 1, -1, -1):
        for j in range(i, r):
            _reflect(X, i, tau[i], Q, j)
    for a in range(n):  # P is symmetric: make the upper triangle, mirror it
        for b in range(a, n):
            s = 0.0
            for j in range(r):
                s += Q[a, j] * Q[b, j]
            P[a, b] -= s
            P[b, a] = P[a, b]


# --- the recursion -----------------------------------------------------------------------


@njit(cache=True)
def _solve(levels, setup, L, free, fixed, w, dqs, bs):
    """Compose the first L levels on the ``free`` joints (1.0 free, 0.0 pinned at ``fixed``).

    Writes, for every k < L, ``dqs[k]``, the step of levels 0..k with every task at scale 1,
    and ``bs[k]``, its derivative in the scale of task k (task k's own command, projected as
    in the step). ``levels`` = (J, dx, rows, tol, tol2, eye) and ``setup`` = (projection,
    lam2, eps2, eye_d), as made by :func:`compose`; ``w`` is the scratch of :func:`_work`.
    """
    J, dx, rows, tol, tol2, eye = levels
    projection, lam2, eps2, eye_d = setup
    P, M, A, G, U, d, y, X, tau, Q, x, v = w
    n = J.shape[1]
    for i in range(n):  # N_0 = W = diag(free)
        for j in range(n):
            P[i, j] = free[i] if i == j else 0.0
    dq = dqs[0]
    dq[:] = fixed
    for k in range(L):
        r0, m = rows[k], rows[k + 1] - rows[k]
        Jk, dxk, b = J[r0 : r0 + m], dx[r0 : r0 + m], bs[k]
        if k:
            dqs[k][:] = dqs[k - 1]
            dq = dqs[k]
        if eye[k]:
            # J = I: (I W)⁺ = W and (I N)⁺ = N are projectors, so A⁺ = A / eye_d, no
            # decomposition; J Δq = Δq, and N_0..k becomes 0.
            if projection:
                for i in range(n):
                    x[i] = (dxk[i] - fixed[i]) * free[i] / eye_d
                    b[i] = dxk[i] * free[i] / eye_d
                if k:
                    _project(P, x, v)
                    _project(P, b, v)
            else:
                for i in range(n):
                    y[i] = dxk[i] - dq[i]
                for i in range(n):
                    s, t = 0.0, 0.0
                    for j in range(n):
                        s += P[i, j] * y[j]
                        t += P[i, j] * dxk[j]
                    x[i], b[i] = s / eye_d, t / eye_d
            for i in range(n):
                dq[i] += x[i]
            P[:, :] = 0.0
            continue
        Mk, Ak = M[:m], A[:m]
        for i in range(m):  # M = J_k N_0..k-1, whose row space N_0..k loses
            for col in range(n):
                if k == 0:  # N_0 = W is diagonal
                    Mk[i, col] = Jk[i, col] * free[col]
                    continue
                s = 0.0
                for j in range(n):
                    s += Jk[i, j] * P[j, col]
                Mk[i, col] = s
        for i in range(m):
            s = 0.0
            for j in range(n):
                s += Jk[i, j] * (fixed[j] if projection else dq[j])
            x[i] = dxk[i] - s
            for col in range(n):
                # projection: Δq_k = (J_k W)⁺ (dx_k - J_k Δq_sat), added as N_0..k-1 Δq_k;
                # task_priority: Δq_k = (J_k N_0..k-1)⁺ (dx_k - J_k Δq_k-1).
                Ak[i, col] = Jk[i, col] * free[col] if projection else Mk[i, col]
        # Flat buffers reshaped stay C-contiguous: one compiled version serves every caller.
        Gk, Uk = G[: m * m].reshape((m, m)), U[: m * m].reshape((m, m))
        dk = d[:m]
        _command(Ak, tol2[k], lam2, eps2, x[:m], dxk, v, b, Gk, Uk, dk, y[: 4 * m].reshape((4, m)))
        if projection and k:
            _project(P, v, x)
            _project(P, b, x)
        for i in range(n):
            dq[i] += v[i]
        if k < L - 1:
            shrink(P, Mk, tol[k], X[: n * m].reshape((n, m)), tau, Q)


@njit(cache=True)
def _project(P, x, scratch):
    """``x[:n] = P x[:n]`` in place (P n x n), through ``scratch`` (n)."""
    n = P.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * x[j]
        scratch[i] = s
    x[:n] = scratch[:n]


@njit(cache=True)
def _work(n, mmax, rmax):
    """Scratch for :func:`_solve` and :func:`_rank`, for n joints, mmax rows in a task and
    rmax rows in all: (P, M, A, G, U, d, y, X, tau, Q, x, v), G, U and X flat."""
    m, r = max(4 * mmax, n), max(rmax, n)
    return (np.empty((n, n)), np.empty((mmax, n)), np.empty((mmax, n)), np.empty(mmax * mmax),
            np.empty(mmax * mmax), np.empty(mmax), np.empty(m), np.empty(n * r), np.empty(r),
            np.empty((n, n)), np.empty(m), np.empty(n))  # fmt: skip


@njit(cache=True)
def _rank(levels, L, mask, rank_tol, w):
    """Rank of the augmented Jacobian of the first L levels with the ``mask`` 0.0 columns
    zeroed. With an identity task among them it is the number of free joints: the identity
    gives every free column a unit singular value."""
    if L == 0:
        return 0
    J, rows, eye = levels[0], levels[2], levels[5]
    n = J.shape[1]
    for k in range(L):
        if eye[k]:
            count = 0
            for i in range(n):
                count += mask[i] != 0.0
            return count
    R = rows[L]
    X, tau = w[7][: n * R].reshape((n, R)), w[8]
    for i in range(R):
        for col in range(n):
            X[col, i] = J[i, col] * mask[col]
    return _pivoted_qr(X, rank_tol[L], tau)


@njit(cache=True)
def _saturate(levels, setup, lo, hi, L, w, sns, ranks, memo, out, sat):
    """SNS with level L - 1 as the task to scale; see the module docstring of ccb.nullspace.

    ``levels``, ``setup`` and ``w`` are :func:`_solve`'s; ``sns`` = (free, fixed, pinned,
    scaled, fallback) is scratch; ``ranks`` = (rank_tol, rank_full) holds the rank tolerance
    and the rank with every joint free (-1 until made) per number of levels; ``memo`` =
    (free, fixed, dqs, bs, count) the solves made so far, entry 0 the unsaturated one: the
    solve of the first L levels is a prefix of the solve of more, for the same saturated
    joints and steps, so searches with fewer tasks reuse them. Prefers the largest scale > 0
    that keeps the last task's direction; if there is none, the fitting step with the
    smallest residual of the last task, whose scale is then the share of the target it
    achieves, ``(J Δq · dx) / ‖dx‖²``. Writes the step to ``out`` and the pinned joints to
    ``sat``; returns (_FOUND or _NONE, scale, number of pinned joints).
    """
    J, dx, rows = levels[0], levels[1], levels[2]
    free, fixed, pinned, scaled, fallback = sns
    rank_tol, rank_full = ranks
    keys_free, keys_fixed, memo_dqs, memo_bs, count = memo
    n = J.shape[1]
    r0, r1 = rows[L - 1], rows[L]
    dx2 = 0.0
    for i in range(r0, r1):
        dx2 += dx[i] * dx[i]
    dx2 = max(dx2, _TINY * _TINY)
    free[:] = 1.0
    fixed[:] = 0.0
    n_sat, exact = 0, True
    have_scaled, scaled_scale, scaled_sat = False, 0.0, 0
    have_fit, fit_residual, fit_share, fit_sat = False, math.inf, 0.0, 0
    while True:
        e = 0 if n_sat == 0 else _recall(keys_free, keys_fixed, count[0], free, fixed)
        if e < 0:
            e = count[0]
            count[0] += 1
            keys_free[e], keys_fixed[e] = free, fixed
            _solve(levels, setup, L, free, fixed, w, memo_dqs[e], memo_bs[e])
        dq, b = memo_dqs[e, L - 1], memo_bs[e, L - 1]
        # The largest excess over the bounds and its first joint.
        worst, j_worst = -math.inf, 0
        for i in range(n):
            over, under = dq[i] - hi[i], lo[i] - dq[i]
            excess = over if over >= under else under
            if excess > worst:
                worst, j_worst = excess, i
        candidate = -1  # 0: dq itself, 1: dq - (1 - s) b, for the least-squares fallback
        scale, j = -1.0, -1
        if worst <= _FEASIBLE:
            if exact:
                out[:] = dq
                return _FOUND, 1.0, n_sat
            candidate = 0
        else:
            scale, j = _max_scale(dq, b, lo, hi, free)
            if scale > 0.0 and exact:
                if not have_scaled or scale > scaled_scale:
                    have_scaled, scaled_scale, scaled_sat = True, scale, n_sat
                    for i in range(n):
                        scaled[i] = dq[i] - (1.0 - scale) * b[i]
            elif scale >= 0.0:
                candidate = 1
        if candidate >= 0:  # the fitter: keep the step with the smaller residual
            t = 0.0 if candidate == 0 else 1.0 - scale
            residual, along = 0.0, 0.0
            for i in range(r0, r1):
                s = 0.0
                for col in range(n):
                    s += J[i, col] * (dq[col] - t * b[col])
                residual += (s - dx[i]) * (s - dx[i])
                along += s * dx[i]
            if not have_fit or residual < fit_residual:
                have_fit, fit_residual, fit_sat = True, residual, n_sat
                fit_share = min(1.0, max(0.0, along / dx2))
                for i in range(n):
                    fallback[i] = dq[i] - t * b[i]
            if candidate == 0:
                break
        if j < 0:  # no critical joint along the scale: take the largest overshoot
            j = j_worst
        if n_sat + 1 >= n:
            break
        for h in (L, L - 1):  # ranks with every joint free, made once on first use
            if rank_full[h] < 0:
                pinned[:] = 1.0
                rank_full[h] = _rank(levels, h, pinned, rank_tol, w)
        pinned[:] = free
        pinned[j] = 0.0
        left = n - n_sat - 1  # free joints once j is pinned: a rank bound
        full = rank_full[L]
        if exact and (left < full or _rank(levels, L, pinned, rank_tol, w) < full):
            exact = False  # from here on the last task is met in least squares only
            if have_scaled:
                break  # no later pass can record a scale, and a scale beats a fallback
        full = rank_full[L - 1]
        if not exact and (left < full or _rank(levels, L - 1, pinned, rank_tol, w) < full):
            break  # saturating j would distort a higher task
        fixed[j] = hi[j] if dq[j] - hi[j] > 0.0 else lo[j]
        free[j] = 0.0
        sat[n_sat] = j
        n_sat += 1
    if have_scaled:
        out[:] = scaled
        return _FOUND, scaled_scale, scaled_sat
    if have_fit:
        out[:] = fallback
        return _FOUND, fit_share, fit_sat
    return _NONE, 0.0, 0


@njit(cache=True)
def _recall(keys_free, keys_fixed, count, free, fixed):
    """The memo entry (>= 1) made with these free joints and fixed steps, or -1."""
    n = free.shape[0]
    for e in range(1, count):
        same = True
        for i in range(n):
            if keys_free[e, i] != free[i] or keys_fixed[e, i] != fixed[i]:
                same = False
                break
        if same:
            return e
    return -1


@njit(cache=True)
def _max_scale(a, b, lo, hi, free):
    """Largest s in [0, 1] with lo <= a - b + s b <= hi on the free joints, and the joint
    that limits it (the most critical one, the first if tied; -1 if none); (-1, -1) if
    a - b itself is out of bounds."""
    n = a.shape[0]
    for i in range(n):
        x = a[i] - b[i]
        if x > hi[i] + _FEASIBLE or x < lo[i] - _FEASIBLE:
            return -1.0, -1
    best, j = math.inf, -1
    for i in range(n):
        if free[i] != 0.0 and abs(b[i]) > _TINY:
            x = a[i] - b[i]
            ratio = ((hi[i] - x) if b[i] > 0.0 else (lo[i] - x)) / b[i]
            if ratio < best:
                best, j = ratio, i
    if j < 0 or best >= 1.0:
        return 1.0, -1
    return max(0.0, best), j


@njit(cache=True)
def compose(J, dx, rows, lo, hi, bounded, projection, lam2, eps2, dq, sat, scales):
    """Compose the stacked tasks into ``dq`` (n), SNS-bounded by [lo, hi] if ``bounded``.

    J (R x n) and dx (R) stack the tasks' rows highest priority first, task k owning rows
    ``rows[k]:rows[k + 1]``; ``projection`` picks the formula, ``lam2`` = λ_max² and
    ``eps2`` = ε² the damping. Writes the step [rad] to ``dq``, the pinned joints in order to
    ``sat`` (n) and each task's scale to ``scales`` (K); returns the number of pinned joints.
    The input must be checked (finite, shapes) by :func:`ccb.nullspace._levels`.
    """
    K = rows.shape[0] - 1
    R, n = J.shape
    mmax = 1
    for k in range(K):
        mmax = max(mmax, rows[k + 1] - rows[k])
    w = _work(n, mmax, R)
    tol, tol2, rank_tol = np.empty(K), np.empty(K), np.empty(K + 1)
    eye = np.empty(K, dtype=np.bool_)
    total = 0.0
    rank_tol[0] = 0.0
    for k in range(K):
        r0, r1 = rows[k], rows[k + 1]
        norm2, trace = 0.0, 0.0
        for i in range(r0, r1):
            for col in range(n):
                norm2 += J[i, col] * J[i, col]
            if r1 - r0 == n:
                trace += J[i, i - r0]
        # J = I exactly iff square with trace n and ‖J‖_F² = n (Cauchy-Schwarz).
        eye[k] = r1 - r0 == n and norm2 == n and trace == n
        tol[k], tol2[k] = RANK_RCOND * math.sqrt(norm2), COMMAND_RCOND**2 * norm2
        total += norm2
        rank_tol[k + 1] = RANK_RCOND * math.sqrt(total)  # of the first k + 1 stacked
    eye_d = 1.0 + (lam2 * (1.0 - 1.0 / eps2) if 1.0 < eps2 and lam2 > 0.0 else 0.0)
    levels, setup = (J, dx, rows, tol, tol2, eye), (projection, lam2, eps2, eye_d)
    E = K * (n - 1) + 1  # solves SNS can make: K searches of n - 1 saturations, and this one
    keys_free, keys_fixed = np.empty((E, n)), np.empty((E, n))
    memo_dqs, memo_bs = np.empty((E, K, n)), np.empty((E, K, n))
    keys_free[0], keys_fixed[0] = 1.0, 0.0  # memo entry 0: no joint saturated
    _solve(levels, setup, K, keys_free[0], keys_fixed[0], w, memo_dqs[0], memo_bs[0])
    dq[:] = memo_dqs[0, K - 1]
    scales[:] = 1.0
    if not bounded:
        return 0
    fits = True
    for i in range(n):
        if dq[i] > hi[i] or dq[i] < lo[i]:
            fits = False
    if fits:  # the fast path
        return 0
    sns = (np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n))
    ranks = (rank_tol, np.full(K + 1, -1))
    memo = (keys_free, keys_fixed, memo_dqs, memo_bs, np.ones(1, dtype=np.int64))
    for L in range(K, 0, -1):
        found, scale, n_sat = _saturate(levels, setup, lo, hi, L, w, sns, ranks, memo, dq, sat)
        if found == _FOUND:
            for i in range(n):
                dq[i] = min(max(dq[i], lo[i]), hi[i])
            scales[L - 1] = scale
            scales[L:] = 0.0
            return n_sat
    dq[:] = 0.0
    scales[:] = 0.0
    return 0


@njit(cache=True)
def composer_step(q, limits, centre, J, dx, rows, projection, lam2, eps2):
    """The Composer's step [rad] at q: ``compose`` of its tasks and, if ``centre``, the
    joint-centring task J = I below them, within the step bounds.

    ``limits`` (7 x n) holds per joint: -reach, reach [rad], q_lo + margin, q_hi - margin,
    q_mid [rad], half range [rad] and the centring gain -centering · half range [rad].
    """
    n = q.shape[0]
    neg_reach, reach, lo_in, hi_in = limits[0], limits[1], limits[2], limits[3]
    mid, half, gain = limits[4], limits[5], limits[6]
    lo, hi = np.empty(n), np.empty(n)
    for i in range(n):  # step_bounds' operations, with the constants made once
        lo[i] = max(neg_reach[i], min(0.0, lo_in[i] - q[i]))
        hi[i] = min(reach[i], max(0.0, hi_in[i] - q[i]))
    if centre:
        R = J.shape[0]
        Jc, dxc = np.zeros((R + n, n)), np.empty(R + n)
        rows_c = np.empty(rows.shape[0] + 1, np.int64)
        Jc[:R], dxc[:R], rows_c[:-1] = J, dx, rows
        rows_c[-1] = R + n
        for i in range(n):
            Jc[R + i, i] = 1.0
            u = (q[i] - mid[i]) / half[i]
            dxc[R + i] = gain[i] * u**3
        J, dx, rows = Jc, dxc, rows_c
    K = rows.shape[0] - 1
    dq = np.empty(n)
    compose(
        J, dx, rows, lo, hi, True, projection, lam2, eps2, dq, np.empty(n, np.int64), np.empty(K)
    )
    return dq
