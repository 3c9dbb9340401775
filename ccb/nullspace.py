"""Composing controllers by nullspace projection, under joint limits (pure numpy).

A task is a pair ``(J, dx)``: a Jacobian ``J`` (m x n) and the step ``dx`` (m) its
controller wants in task space. A joint-space task (``screw``) uses a selector row as ``J``.
Tasks are given highest priority first, as :class:`ccb.composition.Composition` orders them.

Formulas (``formula=``):

- ``"projection"`` (default; the paper's form, "j subject to i")::

      Δq = Δq_1 + N_1 Δq_2 + N_12 Δq_3 + ...,      Δq_k = J_k⁺ dx_k

  where ``N_1..k`` projects onto the nullspace of the *augmented* Jacobian [J_1; ..; J_k], so
  a lower task never disturbs any higher one (not only the one just above it). Each
  controller's own command is projected; the nullspace motion is not corrected for what
  the higher tasks already did, which is what the paper composes. A lower task therefore
  progresses only by the share of its command that survives the projection (what the
  point-wise estimate measures) and converges more slowly than under ``task_priority``.
- ``"task_priority"`` (Siciliano-Slotine 1991, Baerlocher-Boulic 2004)::

      Δq_k = Δq_(k-1) + (J_k N_1..k-1)⁺ (dx_k - J_k Δq_(k-1))

  which compensates each task for the motion of the higher ones, so a compatible lower task
  is tracked exactly.

Pseudo-inverses. Commands use a damped least-squares inverse whose damping switches on
near singularities only (Nakamura-Hanafusa 1986, Maciejewski-Klein 1988), applied per
singular value so well-conditioned directions stay exact. Projectors use the *exact*
pseudo-inverse: ``I - J⁺_λ J`` is not idempotent and ``J (I - J⁺_λ J) = λ²(JJᵀ+λ²)⁻¹J ≠ 0``,
so a damped projector would let lower tasks leak into higher ones. The exact projector
``I - QᵣQᵣᵀ`` (Qᵣ an orthonormal basis of J's row space) needs no 1/σ, so it is bounded at
singularities too, and ``J N ≈ 0`` to rounding. Augmented projectors are built recursively,
``N_1..k = N_1..k-1 - (J_k N_1..k-1)⁺ (J_k N_1..k-1)``.

Numerics, chosen for the hot loop (one call per controller update, m <= 6, n ~ 7): the
row-space basis comes from a column-pivoted QR (LAPACK geqp3, backward stable and rank
revealing, ~2.5x cheaper here than an SVD); commands come from the eigen-decomposition of the
small Gram matrix JJᵀ (σ² = its eigenvalues), whose squared conditioning is harmless for a
damped command. Singular values below ``RANK_RCOND ‖J‖_F`` count as zero in projectors and
below ``COMMAND_RCOND ‖J‖_F`` in commands (above the Gram matrix's rounding). Shortcuts that
keep these results (up to rounding): an identity task (J = I, e.g. the composer's
joint-centring task) needs no decomposition, since J W and J N are projectors and so their
own pseudo-inverses; SNS reuses every solve it already made (the solve of the first L tasks
is a prefix of the solve of all of them, for the same saturated joints), and its per-joint
tests run on Python floats, cheaper than numpy calls for n ~ 7.

Joint limits: Saturation in the Null Space (SNS; Flacco, De Luca, Khatib, ICRA 2012 and
IEEE T-RO 2015), adapted to the recursive projection. :func:`step_bounds` turns position
limits (less a margin) and velocity limits into per-joint bounds ``lo <= Δq <= hi`` that
always contain 0. :func:`compose` then

1. composes all tasks; if the step is within bounds it is returned as is (the fast path);
2. otherwise saturates the most critical joint at the bound it breaks: the first joint to
   leave its bounds as the lowest task is scaled up from 0 (Flacco's choice; the largest
   overshoot if even s = 0 does not fit). The joint leaves every task Jacobian (its
   column is zeroed, ``N_0 = W`` selects the free joints) and its fixed motion is charged
   to every task (``dx_k - J_k Δq_sat``). It recomposes and repeats until the step fits;
3. at each pass it also records the largest scale s in (0, 1] of the lowest task that fits
   with the higher tasks whole. While the free joints keep the augmented rank, every task
   is met exactly and the first fitting step ends the search. Past that point the lowest
   task can be met in least squares only; saturation goes on while the tasks above keep
   their rank. The largest recorded scale wins (SNS); if no scale above 0 fits, the
   fitting step with the smallest residual of the lowest task does, and its scale is the
   share of the target it achieves. If nothing fits, that task is given up (scale 0) and
   the search starts again with the tasks above it.

Step 3's least-squares fallback departs from SNS, which only scales: a scaled step keeps
the task's direction but is 0 whenever the free joints cannot produce that direction, and
a gradient loop then stalls at the limit, while the least-squares step still descends.

A naive clip of the composed step drops the clipped joint's share of every task and no
other joint takes it over: near a limit the error then shrinks only by the share the
nullspace gives that joint (1 - g·n_i² per update, for gain g and unit nullspace vector
n), so a 300-update walkout stalls. SNS hands the share to the free joints. The result is a
:class:`ComposedStep`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import lapack

from ccb.errors import ControllerError

DEFAULT_DAMPING = 0.05
"""λ_max, the damping at an exact singularity. # [task units per rad]"""
DEFAULT_THRESHOLD = 0.1
"""ε, the singular value below which damping starts. # [task units per rad]"""
DEFAULT_MARGIN = 1e-3
"""Distance kept from each position limit. # [rad] (or [m] for prismatic joints)"""
RANK_RCOND = 1e-10
"""Singular values below RANK_RCOND * ‖J‖_F count as zero in ranks and projectors."""
COMMAND_RCOND = 1e-6
"""Singular values below COMMAND_RCOND * ‖J‖_F are not commanded (Gram rounding is ~1e-8)."""
FORMULAS = ("projection", "task_priority")

_FEASIBLE = 1e-12  # [rad] slack when testing a step against its bounds
_TINY = 1e-12  # a command shorter than this counts as zero # [rad]
_syev = lapack.dsyev
_geqp3 = lapack.dgeqp3
_orgqr = lapack.dorgqr


@dataclass(frozen=True, slots=True, eq=False)
class ComposedStep:
    """One composed joint step and how the joint limits shaped it."""

    dq: np.ndarray
    """The joint step, within the step bounds. # [rad]"""
    saturated: tuple[int, ...] = ()
    """Joints SNS pinned at a bound, in the order it pinned them."""
    task_scales: tuple[float, ...] = ()
    """Per task, highest first: 1 met in full, s in (0, 1) scaled down (or, if the limits
    left only a least-squares step, the share of its target met), 0 given up."""


class StepBounds(NamedTuple):
    """Per-joint bounds on one step, ``lo <= Δq <= hi`` with ``lo <= 0 <= hi``. # [rad]"""

    lo: np.ndarray
    hi: np.ndarray


def step_bounds(
    q: np.ndarray,
    q_lo: np.ndarray,
    q_hi: np.ndarray,
    v_max: np.ndarray | float,
    dt: float,
    margin: float = DEFAULT_MARGIN,
) -> StepBounds:
    """Bounds on Δq that keep q inside [q_lo + margin, q_hi - margin] and |Δq| <= v_max dt.

    A joint already inside the margin (or outside its limits) may stay or move back, never
    further out, so 0 is always allowed and the result never leaves [q_lo, q_hi].
    """
    q, q_lo, q_hi = (_vector(a, name) for a, name in ((q, "q"), (q_lo, "q_lo"), (q_hi, "q_hi")))
    v = _finite(np.asarray(v_max, dtype=float), "v_max")
    if not q.shape == q_lo.shape == q_hi.shape or v.ndim > 1 or v.size not in (1, q.size):
        raise ControllerError("q, q_lo, q_hi (and v_max, unless a scalar) need one entry a joint.")
    if np.any(q_lo > q_hi) or np.any(v < 0) or not 0 < dt < math.inf or not margin >= 0:
        raise ControllerError("Limits need q_lo <= q_hi, v_max >= 0, dt > 0 and margin >= 0.")
    reach = v * dt
    lo = np.maximum(-reach, np.minimum(0.0, q_lo + margin - q))
    hi = np.minimum(reach, np.maximum(0.0, q_hi - margin - q))
    return StepBounds(lo, hi)


def damped_pinv(
    J: np.ndarray, damping: float = DEFAULT_DAMPING, threshold: float = DEFAULT_THRESHOLD
) -> np.ndarray:
    """Damped least-squares inverse ``Jᵀ(JJᵀ + λ²I)⁻¹`` (n x m), damped near singularities.

    Each singular value σ gets its own λ² = (1 - (σ/ε)²) λ_max² when σ < ε, else 0, with
    λ_max = ``damping`` and ε = ``threshold``: the Nakamura/Maciejewski schedule applied to
    every small σ rather than only the smallest, so directions away from the singularity
    are not damped. The gain σ/(σ² + λ²) is continuous, tends to 0 at σ = 0, and
    ‖J⁺‖ <= 1/(2 λ_max √(1 - λ_max²/ε²)) when ε >= √2 λ_max (1/ε otherwise); with the
    defaults that is 1.15/(2 λ_max). ``damping = 0`` gives the exact pseudo-inverse.
    """
    J = _matrix(J, "J")
    _check_damping(damping, threshold)
    U, d = _dls(J, (COMMAND_RCOND * _norm(J)) ** 2, damping * damping, threshold * threshold)
    return J.T / d if U is None else J.T @ (U / d) @ U.T


def nullspace_projector(J: np.ndarray, rcond: float = RANK_RCOND) -> np.ndarray:
    """``N = I - J⁺J`` (n x n) with the exact pseudo-inverse, so ``J N ≈ 0`` to rounding.

    The exact inverse is used even where commands are damped: a damped projector is not a
    projector and lets lower tasks disturb higher ones. Singular values below
    ``rcond * ‖J‖_F`` count as zero.
    """
    J = _matrix(J, "J")
    return _shrink(np.eye(J.shape[1]), J, rcond * _norm(J))


def project_onto_nullspace_of(
    jacobians: Sequence[np.ndarray], dq: np.ndarray, rcond: float = RANK_RCOND
) -> np.ndarray:
    """``N(J_aug) dq``: the part of ``dq`` that moves none of the (higher) tasks."""
    dq = _vector(dq, "dq")
    if not len(jacobians):
        return dq.copy()
    J = np.vstack([_matrix(j, "J") for j in jacobians])
    if J.shape[1] != dq.shape[0]:
        raise ControllerError(f"Jacobians have {J.shape[1]} columns but dq has {dq.shape[0]}.")
    return nullspace_projector(J, rcond) @ dq


def compose(
    tasks: Sequence[tuple[np.ndarray, np.ndarray]],
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    formula: str = "projection",
    damping: float = DEFAULT_DAMPING,
    threshold: float = DEFAULT_THRESHOLD,
) -> ComposedStep:
    """Compose tasks ``(J_k, dx_k)``, highest priority first, into one joint step.

    ``J_k`` is m_k x n (a vector is one row, e.g. a joint selector) and ``dx_k`` the m_k
    task-space step its controller wants. ``formula`` is ``"projection"`` (the default, the
    paper's) or ``"task_priority"``; see the module docstring. With ``bounds = (lo, hi)``
    (from :func:`step_bounds`) the step is shaped by SNS and always lies within them;
    without, it is the plain composition. ``damping`` and ``threshold`` are λ_max and ε of
    :func:`damped_pinv`. Raises :class:`ControllerError` on malformed or non-finite input.
    """
    levels = _levels(tasks)
    solve = _solver(formula, damping, threshold)
    if bounds is None:
        dq, _ = solve(levels, None, None)
        return ComposedStep(dq, (), (1.0,) * len(levels))
    lo, hi = _bounds(bounds, levels[0][0].shape[1])
    return _sns(levels, lo, hi, solve)


def _solver(formula: str, damping: float, threshold: float) -> _Solver:
    """The checked, reusable solver of :func:`compose` (the Composer keeps one)."""
    if formula not in FORMULAS:
        raise ControllerError(f"Unknown formula {formula!r}; use one of {', '.join(FORMULAS)}.")
    _check_damping(damping, threshold)
    return _Solver(formula == "projection", damping * damping, threshold * threshold)


def pointwise_prediction(
    tasks_or_jacobians: Sequence,
    commands: Sequence[np.ndarray] | None = None,
    *,
    damping: float = DEFAULT_DAMPING,
    threshold: float = DEFAULT_THRESHOLD,
) -> float:
    """The paper's point-wise estimate ‖N(J_i) Δq_j‖ / ‖Δq_j‖, generalised to a chain.

    Items are highest priority first: Jacobians with their controllers' own ``commands``
    Δq_k, or tasks ``(J_k, dx_k)``, whose commands default to Δq_k = J_k⁺ dx_k. Each lower
    task k keeps the share r_k = ‖N(J_1..k-1) Δq_k‖ / ‖Δq_k‖ of its command that the
    augmented nullspace of the tasks above lets through (1 if Δq_k ≈ 0); the chain's
    estimate is the product of the r_k for k >= 2, in [0, 1]: 1 when the tasks are
    decoupled, lower the more they conflict.
    """
    items = list(tasks_or_jacobians)
    if commands is None:
        levels = _levels(items)
        jacobians = [J for J, *_ in levels]
        commands = [damped_pinv(J, damping, threshold) @ dx for J, dx, *_ in levels]
    else:
        jacobians = [_matrix(_jacobian_of(item), "J") for item in items]
        commands = [_vector(c, "command") for c in commands]
        if len(commands) != len(jacobians):
            raise ControllerError("Give one command per Jacobian.")
        if any(c.shape[0] != J.shape[1] for c, J in zip(commands, jacobians, strict=True)):
            raise ControllerError("Every command needs one entry per Jacobian column.")
    if not jacobians:
        raise ControllerError("A point-wise prediction needs at least one task.")
    if len({J.shape[1] for J in jacobians}) > 1:
        raise ControllerError("All Jacobians need the same number of joint columns.")
    P = np.eye(jacobians[0].shape[1])
    share = 1.0
    for k, (J, dq) in enumerate(zip(jacobians, commands, strict=True)):
        size = math.sqrt(dq @ dq)
        if k and size > _TINY:
            share *= float(np.linalg.norm(P @ dq)) / size
        P = _shrink(P, J @ P, RANK_RCOND * _norm(J))
    return min(1.0, max(0.0, share))


# --- the recursion ---------------------------------------------------------------------


class _Solver:
    """The composition on a set of free joints; saturated joints stay at ``fixed``."""

    __slots__ = ("projection", "lam2", "eps2", "eye_d")

    def __init__(self, projection: bool, lam2: float, eps2: float) -> None:
        self.projection, self.lam2, self.eps2 = projection, lam2, eps2
        # An identity task's A = J W (or J N) is a projector, whose singular values are 1 or
        # 0, so A⁺ = A / d with d = 1 + λ(1)² (what _dls gives; no eigen-decomposition).
        self.eye_d = 1.0 + (lam2 * (1.0 - 1.0 / eps2) if 1.0 < eps2 and lam2 > 0.0 else 0.0)

    def __call__(self, levels, free, fixed, prefixes=None):
        """Return the step with every task at scale 1, and what :func:`_direction` needs.

        ``free`` (bool, n) marks the joints still free and ``fixed`` holds the steps of the
        saturated ones; both None means no joint is saturated (the fast path). A list
        ``prefixes`` receives the same pair for every prefix ``levels[:k + 1]``.
        """
        projection, lam2, eps2 = self.projection, self.lam2, self.eps2
        last = len(levels) - 1
        W = None if free is None else free.astype(float)
        P = None if W is None else np.diag(W)  # N_0 = W
        dq = fixed
        for k, (J, dx, tol, tol2, eye) in enumerate(levels):
            if eye:
                # J = I: (I W)⁺ = W, (I N)⁺ = N, and J Δq = Δq; N_1..k becomes 0.
                U, d = _EYE_TASK, self.eye_d
                if projection:
                    A = W
                    step = _apply(A, U, d, dx if fixed is None else dx - fixed)
                    if k:
                        step = P @ step
                else:
                    A = P
                    step = _apply(A, U, d, dx if dq is None else dx - dq)
            else:
                if projection:
                    # Δq_k = (J_k W)⁺ (dx_k - J_k Δq_sat), added as N_1..k-1 Δq_k.
                    A = J if W is None else J * W
                    x = dx if fixed is None else dx - J @ fixed
                else:
                    # Δq_k = Δq_k-1 + (J_k N_1..k-1)⁺ (dx_k - J_k Δq_k-1). J diag(W) = J W.
                    A = J if P is None else (J * W if k == 0 else J @ P)
                    x = dx if dq is None else dx - J @ dq
                if A.shape[0] == 1:
                    U, d = _dls(A, tol2, lam2, eps2)
                    step = A[0] * (x[0] / d)
                else:  # _dls and _apply, inlined for the hot loop
                    d, U, info = _syev(A @ A.T)
                    if info:
                        raise ControllerError(
                            "The eigen-decomposition of a task Gram matrix failed."
                        )
                    wmin = d[0]  # ascending
                    if not (wmin > tol2 and (wmin >= eps2 or lam2 == 0.0)):
                        if lam2 > 0.0 and eps2 > 0.0:
                            d = d + lam2 * np.maximum(0.0, 1.0 - d / eps2)
                        d = np.where(d > tol2, d, np.inf)
                    step = (U @ ((x @ U) / d)) @ A
                if projection and k:
                    step = P @ step
            dq = step if dq is None else dq + step
            if prefixes is not None or k == last:
                tail = (A, U, d, P if projection and k else None, dx)
                if k == last:
                    if prefixes is not None:
                        prefixes.append((dq, tail))
                    return dq, tail
                prefixes.append((dq, tail))
            if eye:
                P = np.zeros((J.shape[1], J.shape[1]))
            else:
                # N_1..k from J_k N_1..k-1, which is A except for projection's k >= 1.
                P = _shrink(P, J @ P if projection and k else A, tol)
        raise AssertionError("unreachable")


_EYE_TASK = object()  # the U of an identity task's factors: A⁺ = A / d (see _Solver)


def _direction(tail) -> np.ndarray:
    """d(step)/d(scale of the last task): its own command, projected as in the step."""
    A, U, d, P, dx = tail
    b = _apply(A, U, d, dx)
    return b if P is None else P @ b


def _sns(levels, lo, hi, solve) -> ComposedStep:
    """Saturation in the null space: see the module docstring."""
    K = len(levels)
    solve = _Memo(solve)
    first = solve(levels, None, None, ())
    lo_l, hi_l = lo.tolist(), hi.tolist()
    fits = True  # within bounds; Python floats are cheaper than numpy calls for n ~ 7
    for d, low, high in zip(first[0].tolist(), lo_l, hi_l, strict=True):
        if d > high or d < low:
            fits = False
            break
    if fits:  # the fast path
        return ComposedStep(first[0], (), (1.0,) * K)
    ranks = _Ranks(levels)
    for L in range(K, 0, -1):
        found = _saturate(levels[:L], lo, hi, solve, ranks, (lo_l, hi_l))
        if found is not None:
            dq, saturated, scale = found
            scales = (1.0,) * (L - 1) + (scale,) + (0.0,) * (K - L)
            return ComposedStep(np.minimum(np.maximum(dq, lo), hi), saturated, scales)
    return ComposedStep(np.zeros(lo.shape[0]), (), (0.0,) * K)


def _saturate(levels, lo, hi, solve, ranks=None, bounds=None):
    """SNS with the last of ``levels`` as the task to scale: ``(dq, saturated, scale)``.

    ``solve`` is a :class:`_Memo` and ``ranks`` the :class:`_Ranks` of ``levels``' prefixes,
    both shared between calls; ``bounds`` is (lo, hi) as lists, if known. Prefers the
    largest scale > 0 that keeps the last task's direction; if there is none, the fitting
    step with the smallest residual of the last task, whose scale is then the share of the
    target it achieves, ``(J Δq · dx) / ‖dx‖²``. Returns None when no step fits and keeps
    the tasks above.

    The per-joint tests run on Python floats: for n ~ 7 that is cheaper than numpy calls,
    with the same IEEE operations.
    """
    n = lo.shape[0]
    J_last, dx_last = levels[-1][0], levels[-1][1]
    dx2 = max(float(dx_last @ dx_last), _TINY * _TINY)
    lo_l, hi_l = bounds or (lo.tolist(), hi.tolist())
    free = fixed = scaled = fallback = rank_all = rank_higher = None
    free_l = [True] * n
    saturated: list[int] = []
    key: tuple = ()  # the saturated joints with their fixed steps, sorted
    exact = True  # the free joints can still meet every task exactly
    while True:
        dq, tail = solve(levels, free, fixed, key)
        dq_l = dq.tolist()
        # The largest excess over the bounds and its first joint (np.argmax's choice).
        worst, j_worst = -math.inf, 0
        for i in range(n):
            over, under = dq_l[i] - hi_l[i], lo_l[i] - dq_l[i]
            e = over if over >= under else under
            if e > worst:
                worst, j_worst = e, i
        if worst <= _FEASIBLE:
            if exact:
                return dq, tuple(saturated), 1.0
            fallback = _fitter(fallback, dq, saturated, J_last, dx_last, dx2)
            break
        b = _direction(tail)
        scale, j = _max_scale(dq_l, b.tolist(), lo_l, hi_l, free_l)
        if scale > 0.0 and exact:
            if scaled is None or scale > scaled[2]:
                scaled = (dq - (1.0 - scale) * b, tuple(saturated), scale)
        elif scale >= 0.0:
            fallback = _fitter(fallback, dq - (1.0 - scale) * b, saturated, J_last, dx_last, dx2)
        if j < 0:  # no critical joint along the scale: take the largest overshoot
            j = j_worst
        if len(saturated) + 1 >= n:
            break
        if rank_all is None:
            ranks = ranks or _Ranks(levels)
            rank_all, rank_higher = ranks.get(len(levels)), ranks.get(len(levels) - 1)
        pinned = np.ones(n, dtype=bool) if free is None else free.copy()
        pinned[j] = False
        left = n - len(saturated) - 1  # free joints once j is pinned: a rank bound
        if exact and (left < rank_all(None) or rank_all(pinned) < rank_all(None)):
            exact = False  # from here on the last task is met in least squares only
            if scaled is not None:
                break  # no later pass can record a scale, and a scale beats a fallback
        if not exact and (left < rank_higher(None) or rank_higher(pinned) < rank_higher(None)):
            break  # saturating j would distort a higher task
        fixed = np.zeros(n) if fixed is None else fixed.copy()
        fixed[j] = hi_l[j] if dq_l[j] - hi_l[j] > 0 else lo_l[j]
        key = tuple(sorted(key + ((j, fixed[j]),)))
        free = pinned
        free_l[j] = False
        saturated.append(j)
    if scaled is not None:
        return scaled
    return None if fallback is None else fallback[1:]


def _fitter(best, dq, saturated, J, dx, dx2):
    """The better of ``best`` and ``dq`` by the residual of task (J, dx), with its share;
    ``dx2`` is max(‖dx‖², tiny²)."""
    Jdq = J @ dq
    r = Jdq - dx
    residual = float(r @ r)
    if best is not None and best[0] <= residual:
        return best
    share = float(Jdq @ dx) / dx2
    return residual, dq, tuple(saturated), min(1.0, max(0.0, share))


def _max_scale(a, b, lo, hi, free) -> tuple[float, int]:
    """Largest s in [0, 1] with lo <= a - b + s b <= hi on the free joints, and the joint
    that limits it (the most critical one, the first if tied; -1 if none); (-1, -1) if
    a - b itself is out of bounds. Arguments are lists of floats (``a`` the full step)."""
    a = [x - y for x, y in zip(a, b, strict=True)]
    for x, low, high in zip(a, lo, hi, strict=True):
        if x > high + _FEASIBLE or x < low - _FEASIBLE:
            return -1.0, -1
    best, j = math.inf, -1
    for i, (x, y, low, high, f) in enumerate(zip(a, b, lo, hi, free, strict=True)):
        if f and abs(y) > _TINY:
            ratio = ((high - x) if y > 0 else (low - x)) / y
            if ratio < best:
                best, j = ratio, i
    if j < 0 or best >= 1.0:
        return 1.0, -1
    return max(0.0, best), j


class _Memo:
    """A :class:`_Solver` that remembers, per set of saturated joints and their fixed steps
    (``key``), the solve of every prefix of the longest levels it was given: the solve of
    ``levels[:L]`` is the first L levels of the solve of ``levels``, so SNS on fewer tasks
    reuses the passes it shares with SNS on more."""

    __slots__ = ("solve", "memo")

    def __init__(self, solve: _Solver) -> None:
        self.solve, self.memo = solve, {}

    def __call__(self, levels, free, fixed, key):
        L = len(levels)
        hit = self.memo.get(key)
        if hit is not None and len(hit) >= L:
            return hit[L - 1]
        prefixes: list = []
        out = self.solve(levels, free, fixed, prefixes)
        self.memo[key] = prefixes
        return out


class _Ranks:
    """The :class:`_Rank` of every prefix of some levels, each made on first use."""

    __slots__ = ("levels", "made")

    def __init__(self, levels) -> None:
        self.levels, self.made = levels, {}

    def get(self, L: int) -> _Rank:
        if (rank := self.made.get(L)) is None:
            rank = self.made[L] = _Rank(self.levels[:L])
        return rank


class _Rank:
    """Ranks of one augmented Jacobian restricted to sets of free joints, stacked lazily
    once; the rank with every joint free is memoised.

    With an identity task among the levels the rank is the number of free joints: the
    identity's rows give every free column a unit singular value and a pinned column is 0.
    """

    __slots__ = ("levels", "J", "tol", "eye", "full")

    def __init__(self, levels) -> None:
        self.levels = levels
        self.eye = any(level[4] for level in levels)
        self.J = self.full = None

    def __call__(self, free) -> int:
        if free is None and self.full is not None:
            return self.full
        levels = self.levels
        if not levels:
            rank = 0
        elif self.eye:
            rank = int(free.sum()) if free is not None else levels[0][0].shape[1]
        else:
            if self.J is None:
                J = self.J = levels[0][0] if len(levels) == 1 else np.vstack([v[0] for v in levels])
                self.tol = RANK_RCOND * _norm(J)
            qr, _ = _pivoted_qr(self.J if free is None else self.J * free)
            tol = self.tol
            rank = sum(1 for r in qr.diagonal().tolist() if abs(r) > tol)
        if free is None:
            self.full = rank
        return rank


# --- small linear algebra ----------------------------------------------------------------


def _dls(J: np.ndarray, tol2: float, lam2: float, eps2: float):
    """Factors ``(U, d)`` of the damped inverse ``J⁺ = Jᵀ U diag(1/d) Uᵀ``, from ``JJᵀ = UΣ²Uᵀ``.

    ``d = σ² + λ(σ)²`` with λ(σ)² = λ_max² (1 - σ²/ε²) below ε (see :func:`damped_pinv`),
    and ``d = inf`` (nothing commanded) where σ² <= ``tol2``. A single row, the common
    joint-space task, is done in floats: ``U = None`` and ``d`` a float.
    """
    if J.shape[0] == 1:
        row = J[0]
        w = float(row @ row)
        if w < eps2 and lam2 > 0.0:
            w += lam2 * (1.0 - w / eps2)
        return None, (w if w > tol2 else math.inf)
    w, U, info = _syev(J @ J.T)
    if info:
        raise ControllerError("The eigen-decomposition of a task Gram matrix failed.")
    wmin = w[0]  # ascending
    if wmin > tol2 and (wmin >= eps2 or lam2 == 0.0):  # well conditioned: no damping
        return U, w
    if lam2 > 0.0 and eps2 > 0.0:
        w = w + lam2 * np.maximum(0.0, 1.0 - w / eps2)
    return U, np.where(w > tol2, w, np.inf)


def _apply(J: np.ndarray, U, d, x: np.ndarray) -> np.ndarray:
    """``J⁺ x`` from the factors of :func:`_dls` (or of an identity task, see _Solver)."""
    if U is None:
        return J[0] * (x[0] / d)
    if U is _EYE_TASK:  # J: None (identity), a 0/1 mask W, or a projector N
        if J is None:
            return x / d  # a new array even for d = 1: never alias the caller's dx
        y = x * J if J.ndim == 1 else J @ x
        return y if d == 1.0 else y / d
    return (U @ ((x @ U) / d)) @ J


def _row_basis(M: np.ndarray, tol: float) -> np.ndarray:
    """An orthonormal basis (n x r) of the row space of ``M``, by column-pivoted QR of Mᵀ.

    Pivoting sorts |R_ii| downwards, so the rank is the count of |R_ii| > ``tol``.
    """
    qr, tau = _pivoted_qr(M)
    last = tau.shape[0] - 1
    r = (
        last + 1
        if abs(qr[last, last]) > tol
        else int(np.count_nonzero(np.abs(qr.diagonal()) > tol))
    )
    if r == 0:
        return qr[:, :0]
    return _orgqr(qr if r == qr.shape[1] else qr[:, :r], tau[:r])[0]


def _pivoted_qr(M: np.ndarray):
    """Column-pivoted QR of ``Mᵀ`` (LAPACK geqp3), as its packed factor and ``tau``."""
    qr, _, tau, _, info = _geqp3(M.T)
    if info:
        raise ControllerError("The QR factorisation of a task Jacobian failed.")
    return qr, tau


def _shrink(P: np.ndarray | None, M: np.ndarray, tol: float) -> np.ndarray:
    """``P - M⁺M`` for ``M = J P`` (P None: identity): the nullspace of one more task."""
    Q = _row_basis(M, tol)
    if P is None:
        P = _eye(M.shape[1])
    return P - Q @ Q.T if Q.shape[1] else P


_EYES: dict[int, np.ndarray] = {}


def _eye(n: int) -> np.ndarray:
    """A cached, read-only identity (the projector of no task)."""
    eye = _EYES.get(n)
    if eye is None:
        eye = _EYES[n] = np.eye(n)
        eye.flags.writeable = False
    return eye


def _norm(J: np.ndarray) -> float:
    return math.sqrt(np.vdot(J, J))


# --- input checks ------------------------------------------------------------------------


def _levels(tasks) -> list[tuple[np.ndarray, np.ndarray, float, float, bool]]:
    """Normalise tasks to ``(J, dx, projector tol, command tol², J is I)``, checking them."""
    levels = []
    n = None
    for k, task in enumerate(tasks):
        try:
            J, dx = task
        except (TypeError, ValueError):
            raise ControllerError(f"Task {k} must be a pair (J, dx).") from None
        J = np.asarray(J, dtype=float)
        dx = np.asarray(dx, dtype=float)
        if J.ndim == 1:
            J = J.reshape(1, -1)
        if dx.ndim == 0:
            dx = dx.reshape(1)
        if n is None and J.ndim == 2:
            n = J.shape[1]
        m = dx.shape[0] if dx.ndim == 1 else -1
        if J.ndim != 2 or J.shape != (m, n) or not m or not n:
            raise ControllerError(
                f"Task {k} needs J of shape (m, n) and dx of shape (m,) with m >= 1 and the "
                f"same n as task 0, got {J.shape} and {dx.shape}."
            )
        norm2 = float(np.vdot(J, J))
        if not math.isfinite(norm2 + np.vdot(dx, dx)):
            raise _NonFinite(f"Task {k} has a NaN or infinite Jacobian or step.")
        # J = I exactly iff square with trace n and ‖J‖_F² = n (Cauchy-Schwarz).
        eye = m == n and (J is _EYES.get(n) or (norm2 == n and float(J.trace()) == n))
        levels.append((J, dx, RANK_RCOND * math.sqrt(norm2), COMMAND_RCOND**2 * norm2, eye))
    if not levels:
        raise ControllerError("Composing needs at least one task.")
    return levels


class _NonFinite(ControllerError):
    """A task with a NaN or infinite Jacobian or step (the Composer turns it into no step)."""


def _bounds(bounds, n: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        raise ControllerError("Step bounds must be a pair (lo, hi).") from None
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    if lo.shape != (n,) or hi.shape != (n,):
        raise ControllerError(f"Step bounds need {n} entries each, one per Jacobian column.")
    if not math.isfinite(lo @ lo + hi @ hi):
        raise ControllerError("Step bounds contain NaN or infinite values.")
    if lo.max() > 0.0 or hi.min() < 0.0:
        raise ControllerError("Step bounds must allow the zero step (lo <= 0 <= hi).")
    return lo, hi


def _check_damping(damping: float, threshold: float) -> None:
    if not (0.0 <= damping < math.inf and 0.0 <= threshold < math.inf):
        raise ControllerError("damping and threshold must be finite and >= 0.")


def _jacobian_of(item):
    if isinstance(item, tuple) and len(item) == 2 and np.ndim(item[0]) == 2:
        return item[0]
    return item


def _finite(a: np.ndarray, name: str) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise ControllerError(f"{name} contains NaN or infinite values.")
    return a


def _vector(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 1:
        raise ControllerError(f"{name} must be a vector, got shape {a.shape}.")
    return _finite(a, name)


def _matrix(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or 0 in a.shape:
        raise ControllerError(f"{name} must be a non-empty matrix, got shape {a.shape}.")
    return _finite(a, name)
